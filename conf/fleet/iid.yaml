# Fleet heterogeneity level iid (paper Fig. 2).
num_facilities: 30
heterogeneity: iid
data_days: 10.0
val_fraction: 0.2
