# Fleet heterogeneity level low (paper Fig. 2).
num_facilities: 30
heterogeneity: low
data_days: 10.0
val_fraction: 0.2
