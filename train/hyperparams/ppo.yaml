# PPO hyperparameters per env id (plain values only; nothing here is evaluated as code).
SideBySide-v0:
  n_envs: 2
  total_timesteps: 300000
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  learning_rate: 0.0003
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  net_arch: [128, 128]
  log_std_init: -1.0
SideBySideLine-v0:
  n_envs: 2
  total_timesteps: 100000
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  learning_rate: 0.0003
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  net_arch: [128, 128]
  log_std_init: -1.0
SideBySideFigure8-v0:
  n_envs: 2
  total_timesteps: 300000
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  learning_rate: 0.0003
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  net_arch: [128, 128]
  log_std_init: -1.0
# A residual correction on the MPC (train/rl.py --residual mpc-bd): the base already holds the
# formation, so explore little (std e^-2.5 = 0.08 of the correction's range) and learn slowly.
SideBySide-v0 residual:
  n_envs: 2
  total_timesteps: 200000
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  learning_rate: 0.0001
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.1
  ent_coef: 0.0
  net_arch: [128, 128]
  log_std_init: -2.5
SideBySideFigure8Obstacles-v0 residual:
  n_envs: 2
  total_timesteps: 200000
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  learning_rate: 0.0001
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.1
  ent_coef: 0.0
  net_arch: [128, 128]
  log_std_init: -2.5
