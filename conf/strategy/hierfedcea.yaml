# Method hierfedcea (see hierfedcea.methods for what it shares and its source paper).
name: hierfedcea
tau: 0.15
min_cluster_size: 3
refine_every: 10
t_warm: 20
t_warm_steps: 20
trust: true
refine: true
tier_map: paper
