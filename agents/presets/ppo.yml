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
  reference:   # v = 40 m/s, look-down d_S = 1.96 m, mu 0.5-1 with steps, actuator 5-10 Hz
    # At 40 m/s a white steering noise of a few mrad drives the car out of the lane in
    # under a second, so the exploration noise is tiny (log_std -4.5: 0.011 x delta_max
    # = 0.55 mrad) and delta_max is 0.05 rad (the largest steady-state need at v = 40 on
    # mu = 0.5 is about 0.014 rad). Observed: look-down dy_S, yaw-rate gyro r, curvature
    # preview rho_ref (v is constant), 4 past samples each and 4 past commands.
    n_envs: 4
    steps: !!float 6e5
    hyperparams:
      n_steps: 512
      batch_size: 512
      n_epochs: 10
      learning_rate: !!float 3e-4
      gamma: 0.99
      gae_lambda: 0.95
      ent_coef: 0.0
      clip_range: 0.2
      policy_kwargs: {net_arch: [64, 64], log_std_init: -4.5}
    env:
      v_range: [40.0, 40.0]
      accel_prob: 0.0
      observe: [dy_S, r, rho_ref]
      delta_max: 0.05
      mu_steps: [0, 2]
    eval:   # best model chosen on the nominal case at v = 40 with abrupt mu steps
      scenario: nominal
      env: {mu_steps: [0, 2]}
