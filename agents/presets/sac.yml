# SAC presets (see ppo.yml for the layout).
default:
  small:
    n_envs: 1
    steps: !!float 3e3
    hyperparams:
      learning_rate: !!float 1e-3
      buffer_size: 100000
      learning_starts: 500
      batch_size: 256
      gamma: 0.98
      tau: 0.02
      train_freq: 1
      gradient_steps: 1
      policy_kwargs: {net_arch: [32, 32]}
    env: {}
  reference:   # Tuned: v = 40 m/s, look-down d_S = 1.96 m, mu steps 0.5-1, actuator 5-10 Hz
    n_envs: 1
    steps: !!float 6e4
    hyperparams:
      learning_rate: !!float 1e-3
      buffer_size: 200000
      learning_starts: 1000
      batch_size: 256
      gamma: 0.98
      tau: 0.02
      train_freq: 1
      gradient_steps: 1
      policy_kwargs: {net_arch: [64, 64]}
    env:
      v: 40.0
