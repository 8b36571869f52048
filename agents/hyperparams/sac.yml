# SAC hyperparameters per env id, in the style of RL Zoo; see ppo.yml for the keys.
# Continuous actions only: the thermostat's Discrete(3) request has no SAC section.
default: &default
  n_timesteps: 30000
  policy: MlpPolicy
  normalize: true  # VecNormalize, observations only (the estimates span decades)
  n_envs: 1
  learning_rate: 3.0e-4
  buffer_size: 100000
  learning_starts: 1000
  batch_size: 256
  tau: 0.005
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  policy_kwargs: {net_arch: [64, 64]}
impulsive/BouncingBall-v0:
  <<: *default
impulsive/RockingBlock-v0:
  <<: *default
impulsive/FrictionPendulum-v0:
  <<: *default
  gamma: 0.995
