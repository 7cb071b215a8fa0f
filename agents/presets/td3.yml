# TD3 presets (see ppo.yml for the layout).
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
      tau: 0.005
      train_freq: 1
      gradient_steps: 1
      policy_kwargs: {net_arch: [32, 32]}
    env: {}
  reference:
    n_envs: 1
    steps: !!float 6e4
    hyperparams:
      learning_rate: !!float 1e-3
      buffer_size: 200000
      learning_starts: 1000
      batch_size: 256
      gamma: 0.98
      tau: 0.005
      train_freq: 1
      gradient_steps: 1
      policy_kwargs: {net_arch: [64, 64]}
    env:
      v_range: [40.0, 40.0]
      accel_prob: 0.0
      observe: [dy_S, r, rho_ref]
      delta_max: 0.05
      mu_steps: [0, 2]
    eval:
      scenario: nominal
      env: {mu_steps: [0, 2]}
