# safe-nav sweep --config examples/sweep.yaml [--executor ray [--address auto]]
# Every combination below is one verification; training stages are shared and everything is cached.
out: sweeps/land
envs: [SafeLandNav-v0]        # train from scratch: data, model (ensemble of 5), SAC
samples: [300, 1000]          # model sizes
seeds: [0, 1]                 # data, model, policy and ground-truth seeds
episodes: [100, 600]          # SAC checkpoints
bounds: [3sigma, local]       # bound kinds (validation split)
grids: [null]                 # null: the env's default grid (201 x 201)
gt_starts: 2000
# runs: [runs/SafeLandNav-v0/default]   # and/or verify the checkpoints of existing run folders
