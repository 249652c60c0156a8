# Clip-only baseline (not private): DP-SGD's per-example clipping on the same tiers and
# Poisson batches as the default, with no noise; nothing is accounted, no epsilon is reported.
# It separates what clipping does to learning from what the noise does.
mode: clip-only
clip_global: 1.0
clip_cluster: 1.0
clip_local: 1.0
local_tier: noised
