# PPO hyperparameters per env id, in the style of RL Zoo (rl-baselines3-zoo/hyperparams).
# n_timesteps: the default budget; policy, n_envs; every other key goes to PPO(...).
default: &default
  n_timesteps: 50000
  policy: MlpPolicy
  normalize: true  # VecNormalize, observations only (the estimates span decades)
  n_envs: 4
  n_steps: 256
  batch_size: 64
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  ent_coef: 0.0
  policy_kwargs: {net_arch: [64, 64]}
impulsive/Thermostat-v0:
  <<: *default
impulsive/BouncingBall-v0:
  <<: *default
impulsive/RockingBlock-v0:
  <<: *default
impulsive/FrictionPendulum-v0:
  <<: *default
  gamma: 0.995
