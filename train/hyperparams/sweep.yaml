# Ray Tune search spaces for `python -m train.sweep` (plain values only; nothing is evaluated).
# Per algorithm and env id: the base hyperparameters are that env's entry in <algo>.yaml;
# `hyperparams` replaces some of them for every trial, `search` draws the others per trial:
#   {loguniform: [low, high]}, {uniform: [low, high]}, {randint: [low, high)}, {choice: [a, b, ...]}
# `trials` is the number of sampled trials, `budget_timesteps` each trial's most env steps,
# evaluated every `eval_every_timesteps` on `eval_env`/`eval_seeds`; ASHA stops the worse half
# of the trials at each rung, never before `grace_timesteps`.
ppo:
  SideBySide-v0:
    trials: 8
    budget_timesteps: 150000
    eval_every_timesteps: 25000
    grace_timesteps: 50000
    eval_env: SideBySideFigure8-v0
    eval_seeds: [100, 101]
    search:
      learning_rate: {loguniform: [1.0e-4, 1.0e-3]}
      gamma: {choice: [0.95, 0.98, 0.99]}
      ent_coef: {uniform: [0.0, 0.005]}
      log_std_init: {uniform: [-2.0, -0.5]}
  SideBySideLine-v0:
    trials: 8
    budget_timesteps: 60000
    eval_every_timesteps: 10000
    grace_timesteps: 20000
    eval_env: SideBySideLine-v0
    eval_seeds: [100, 101]
    search:
      learning_rate: {loguniform: [1.0e-4, 1.0e-3]}
      gamma: {choice: [0.95, 0.98, 0.99]}
      log_std_init: {uniform: [-2.0, -0.5]}
sac:
  SideBySide-v0:
    trials: 6
    budget_timesteps: 60000
    eval_every_timesteps: 10000
    grace_timesteps: 20000
    eval_env: SideBySideFigure8-v0
    eval_seeds: [100, 101]
    search:
      learning_rate: {loguniform: [1.0e-4, 1.0e-3]}
      tau: {choice: [0.005, 0.01, 0.02]}
      gamma: {choice: [0.95, 0.98]}
