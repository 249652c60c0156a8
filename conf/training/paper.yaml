# Paper section VII-B: eta 0.01, E = 5 local steps, B = 64, FedProx mu 0.01.
local_steps: 5
batch_size: 64
lr: 0.01
prox_mu: 0.01
