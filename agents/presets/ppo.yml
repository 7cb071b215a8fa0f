# PPO presets for lanekeep, in lanekeep's own layout (rl-zoo3 cannot load it): keyed by
# scenario (the env preset the agent trains on), with a `default` entry used for any scenario that has no entry of its own. Each scenario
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
  reference:   # Tuned: v = 40 m/s, look-down d_S = 1.96 m, mu 0.5-1 with steps, actuator 5-10 Hz
    # Observed: front and tail look-down sensors dy_S, dy_T (their difference is the
    # heading error, the paper's method II), yaw-rate gyro r and curvature preview rho_ref,
    # 4 past samples each and 4 past commands (v is constant). With dy_S and r alone the
    # policy must form the heading from differences of a 1 cm-noise signal and did not
    # learn to stay in the lane in 600k steps. delta_max 0.05 rad (the largest
    # steady-state need at v = 40 on mu = 0.5 is about 0.014 rad). Reward: dy_S weighted
    # 3x, no jerk term (it dominated the cost under sensor noise and kept the policy
    # sluggish). Best model chosen every 50k steps on 5 nominal episodes with mu steps.
    # 32 envs x 128 steps on the batched env (4096 samples per update), minibatches of
    # 1024, learning rate 8e-4 (40 gradient steps per 4096 samples).
    # The actor is linear in the (normalized) observation, a = W o + b (the critic a 64-64
    # MLP), and explores with gSDE (use_sde: the noise is a linear function of the
    # observation, its matrix redrawn every 8 steps = 0.16 s): with white noise at every
    # 20 ms step the per-step perturbations barely change the return, and with the 64-64
    # tanh actor of the earlier preset every evaluation episode left the lane for the first
    # 0.9M, 1.45M and 1.0M steps (seeds 0, 1, 2), a plateau whose length set the result.
    # log_std_init -3.6: the action noise is about |o| exp(-3.6) ~ 0.13 (o: 24 normalized
    # inputs), as the earlier preset's exp(-2.0). Seeds 0-4 first met the requirement at
    # 0.45-1.3M steps, and their best models reach 0.06-0.11 m on train_reference.py's
    # 20 + 20 episodes (README: across seeds). Tried (seeds 1 and 2) and dropped: the
    # linear actor without gSDE (met only at the last evaluation, 2M steps, at both seeds);
    # the same with lr 1.6e-3 (never); gSDE on the 64-64 tanh actor (seed 1: every
    # evaluation episode left the lane up to 1.55M steps). The earlier
    # preset, the 64-64 tanh actor with white noise (log_std_init -2.0), met it at seed 0
    # at 1.3M steps and not at seeds 1 and 2 (0.205 / 0.308 m; 0.168 / 0.145 m); before it
    # (all at seed 0, 64-64 actor): 16 x 128 with minibatches of 512 met it at 900k steps,
    # 4 x 512 with lr 3e-4 at 1.2M; more envs with lr 3e-4 later or not at all (32 x 64,
    # 64 x 128, 16 x 512, 64 x 32, 16 x 256), larger minibatches (2048) or 5 epochs worse.
    n_envs: 32
    steps: !!float 2e6
    eval_freq: 50000
    hyperparams:
      n_steps: 128
      batch_size: 1024
      n_epochs: 10
      learning_rate: !!float 8e-4
      gamma: 0.99
      gae_lambda: 0.95
      ent_coef: 0.0
      clip_range: 0.2
      use_sde: true
      sde_sample_freq: 8
      policy_kwargs: {net_arch: {pi: [], vf: [64, 64]}, log_std_init: -3.6}
    env:
      v_range: [40.0, 40.0]
      accel_prob: 0.0
      observe: [dy_S, dy_T, r, rho_ref]
      delta_max: 0.05
      mu_steps: [0, 2]
      reward_w_dy: 3.0
      reward_w_jerk: 0.0
    eval:   # best model chosen on the nominal case at v = 40 with abrupt mu steps
      scenario: nominal
      env: {mu_steps: [0, 2]}
  robust:   # margin-aware: the reference sensors and reward plus the loop loss (agents/loop_loss.py)
    # The actor is linear in the (normalized) observation, a = W o + b: the audited
    # linearization is then the policy itself up to its action clip, and the loop loss shapes
    # W directly; the critic stays a 64-64 MLP. The loop loss (mode augment) is added to the
    # actor loss of every 4th PPO gradient step, its gradient clipped to norm 0.5 (coef 10
    # makes it reach that clip whenever a target is missed): the linearization closed around
    # the 12 audit plants (v = 40 x mu 0.5..1 x 5/10 Hz, sampled as the env runs) is pushed to
    # spectral radius < 0.995, disk alpha >= 0.6, least damping >= 0.35, ||H|| <= 0.7 x bound
    # (17), PM >= 42 deg, GM >= 7.5 dB (above the requirements; with ||H|| <= 0.9 x bound
    # the chosen model missed PM 35 deg by 0.9 deg and the bound by 3 %, seed 0). The best
    # model: among the evaluations meeting 0.15 m, those meeting the loop requirements
    # first, then the highest worst disk margin.
    # delta_max 0.1 rad (reference: 0.05): with 0.05 the policy's steering clip was reached
    # from 0.7 x the nominal curvature step on and its linearization held only up to 0.78 x;
    # log_std_init -2.7 keeps the exploration noise in radians as the earlier reference's
    # 0.05 rad and -2.0 (white noise).
    # Tried (seed 0, 1M steps) and dropped: the 64-64 tanh actor of `reference` as it then
    # was, with separate Adam steps on the loop loss (2 x 3e-4 per update: worst alpha
    # 0.06-0.31; 10 x 1e-3: no longer learns to stay in the lane; from 400k steps on:
    # forgets it), and with the loss in the actor loss plus a Jacobian-consistency term (alpha 0.78 at 350k steps, then the
    # network moved away from its linearization: alpha 0.2, PM < 0 at 750k).
    n_envs: 4
    steps: !!float 1.0e6
    eval_freq: 50000
    hyperparams:
      n_steps: 512
      batch_size: 512
      n_epochs: 10
      learning_rate: !!float 3e-4
      gamma: 0.99
      gae_lambda: 0.95
      ent_coef: 0.0
      clip_range: 0.2
      policy_kwargs: {net_arch: {pi: [], vf: [64, 64]}, log_std_init: -2.7}
    env:
      v_range: [40.0, 40.0]
      accel_prob: 0.0
      observe: [dy_S, dy_T, r, rho_ref]
      delta_max: 0.1
      mu_steps: [0, 2]
      reward_w_dy: 3.0
      reward_w_jerk: 0.0
    eval:
      scenario: nominal
      env: {mu_steps: [0, 2]}
    loop:
      v: [40.0]
      mu: [0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
      actuator_hz: [5.0, 10.0]
      targets: {rho_max: 0.995, alpha_min: 0.6, zeta_min: 0.35, H_ratio_max: 0.7,
                pm_min_deg: 42.0, gm_min_db: 7.5}
      weights: {stability: 10.0, disk: 1.0, damping: 1.0, H: 1.0, phase: 1.0, gain: 1.0}
      mode: augment
      coef: 10.0
      grad_clip: 0.5
      every: 4
      steps: 10
      learning_rate: !!float 1e-3
      n_omega: 800
  robust_speed:   # the robust preset over v = 20-40 m/s with the speed observed, gains scheduled on v
    # Same as robust, trained on v in [20, 40] m/s with v observed. The actor is linear in
    # the observation at each speed, with gains quadratic in the observed speed
    # (agents/scheduled.py: a = W(s) o + b(s), W(s) = W0 + s W1 + s^2 W2). The loop loss runs
    # over v = 20, 25, ..., 40 x mu 0.5, 0.75, 1 x 5/10 Hz, every 6th actor step. Tried
    # before (seed 0): one linear law for all speeds (no schedule) reached worst PM 9.2 deg,
    # alpha 0.16 over the 60 audit points. Scheduled (seed 0, 1M steps): over v = 20-40 x
    # mu 0.5-1 x 5/10 Hz stable 60/60, PM >= 35.7 deg, GM >= 6.58 dB, alpha >= 0.64,
    # damping >= 0.34, ||H|| <= 0.77 x bound; linearization valid to 187 % (README).
    n_envs: 4
    steps: !!float 1.0e6
    eval_freq: 50000
    hyperparams:
      n_steps: 512
      batch_size: 512
      n_epochs: 10
      learning_rate: !!float 3e-4
      gamma: 0.99
      gae_lambda: 0.95
      ent_coef: 0.0
      clip_range: 0.2
      policy_kwargs: {net_arch: {pi: [], vf: [64, 64]}, log_std_init: -2.7,
                      features_extractor_class: speed_scheduled,
                      features_extractor_kwargs: {degree: 2}}
    env:
      v_range: [20.0, 40.0]
      accel_prob: 0.0
      observe: [dy_S, dy_T, r, v, rho_ref]
      delta_max: 0.1
      mu_steps: [0, 2]
      reward_w_dy: 3.0
      reward_w_jerk: 0.0
    eval:
      scenario: nominal
      env: {mu_steps: [0, 2]}
    loop:
      v: [20.0, 25.0, 30.0, 35.0, 40.0]
      mu: [0.5, 0.75, 1.0]
      actuator_hz: [5.0, 10.0]
      targets: {rho_max: 0.995, alpha_min: 0.6, zeta_min: 0.35, H_ratio_max: 0.7,
                pm_min_deg: 42.0, gm_min_db: 7.5}
      weights: {stability: 10.0, disk: 1.0, damping: 1.0, H: 1.0, phase: 1.0, gain: 1.0}
      mode: augment
      coef: 10.0
      grad_clip: 0.5
      every: 6
      steps: 10
      learning_rate: !!float 1e-3
      n_omega: 800
