# @package _global_
# Every experiment of the paper (docs/results.md): jobs shared between experiments run once.
defaults:
  - table2
  - heterogeneity
  - privacy
  - coldstart
  - communication
  - byzantine
  - ablations
