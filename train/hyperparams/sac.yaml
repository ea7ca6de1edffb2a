# SAC hyperparameters per env id (plain values only).
SideBySide-v0:
  n_envs: 1
  total_timesteps: 100000
  buffer_size: 200000
  batch_size: 256
  learning_rate: 0.0003
  gamma: 0.98
  tau: 0.01
  learning_starts: 2000
  train_freq: 1
  gradient_steps: 1
  net_arch: [128, 128]
