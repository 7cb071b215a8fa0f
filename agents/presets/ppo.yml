# PPO presets for lanekeep, rl-zoo3 style: keyed by scenario (the env preset the agent trains
# on), with a `default` entry used for any scenario that has no entry of its own. Each scenario
# maps preset names to {hyperparams, env, n_envs, steps}. Any hyperparameter is overridable
# from the command line (`--params key:value`), any env kwarg with `--env-kwargs key:value`.
default:
  small:   # a few thousand steps: smoke tests and the README demo
    n_envs: 2
    steps: !!float 4e3
    hyperparams:
      n_steps: 512
      batch_size: 256
      n_epochs: 4
      learning_rate: !!float 3e-4
      gamma: 0.98
      gae_lambda: 0.95
      ent_coef: 0.0
      clip_range: 0.2
      policy_kwargs: {net_arch: [32, 32], log_std_init: -1.0}
    env: {}
  reference:   # Tuned: v = 40 m/s, look-down d_S = 1.96 m, mu steps 0.5-1, actuator 5-10 Hz
    n_envs: 4
    steps: !!float 3e5
    hyperparams:
      n_steps: 1024
      batch_size: 512
      n_epochs: 10
      learning_rate: !!float 3e-4
      gamma: 0.98
      gae_lambda: 0.95
      ent_coef: 0.0
      clip_range: 0.2
      policy_kwargs: {net_arch: [64, 64], log_std_init: -1.0}
    env:
      v: 40.0
