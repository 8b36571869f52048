# The two training tasks per env id (algorithm-independent).
# excite: the ExcitationReward wrapper over EstimatorWrapper, on the evaluation scenario
#   of agents/evaluation.py (its dt, duration, start, noise and dwell bound); the keys
#   here are the reward's variant and energy weight.
# control: the plant's own reward under the parameter randomisation given here
#   (drawn at every reset), the episode length max_episode_steps, and the dwell bound
#   of the estimator for --estimates (known: parameters given to it at their true values;
#   hold: true shows each estimate at its last identifiable value, EstimatorWrapper's hold).
#   A section takes only these keys; training refuses any other.
impulsive/Thermostat-v0:
  excite: {variant: truth-free, energy_weight: 0.1}
  control:
    env_kwargs: {randomize: {a: [1.0, 1.6]}}
    max_episode_steps: 500
    dwell: 1.0
impulsive/BouncingBall-v0:
  # privileged: SAC 100k lowered the learned input's stage-1 error from 28.4 % (truth-free)
  # to 8.3 % (README, the agents' tables); the policy itself needs no truth
  excite: {variant: privileged, energy_weight: 0.1}
  control:
    env_kwargs: {randomize: {g: [7.0, 12.0], e: [0.6, 0.9]}}
    max_episode_steps: 500
    dwell: 0.5
impulsive/RockingBlock-v0:
  excite: {variant: truth-free, energy_weight: 0.1}
  control:
    env_kwargs: {randomize: {p: [1.5, 2.5]}}
    max_episode_steps: 400
    dwell: 0.4
impulsive/FrictionPendulum-v0:
  excite: {variant: truth-free, energy_weight: 0.1}
  control:
    env_kwargs: {randomize: {a0: [0.1, 0.3]}, dt: 0.1}
    max_episode_steps: 300
    dwell: 5.0
