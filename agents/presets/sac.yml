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
  reference:   # Tuned: v = 40 m/s, look-down d_S = 1.96 m, mu 0.5-1 with steps, actuator 5-10 Hz
    # Same sensors and reward as the PPO reference preset (see ppo.yml). 4 envs with 2
    # gradient steps per vector step (update-to-data ratio 0.5) to fit 15 minutes on 2
    # cores. Small state-dependent exploration (gSDE, log_std -4) also during warm-up:
    # uniform random actions leave the lane within ~0.3 s at 40 m/s. Activations: SB3's
    # default ReLU. A ReLU net is piecewise linear, so its linearization at the lane centre
    # holds only for small inputs (seed 0: 10 % deviation from 0.27 % of the nominal curvature
    # step). `activation_fn: tanh` was tried (seed 0): it also meets the requirement (max
    # peak 0.103 m, 518 s) but learned a steering trim of 7.1 mrad, around which the
    # zero-history linearization is off by 57 % at every amplitude.
    n_envs: 4
    steps: !!float 1.5e5
    eval_freq: 10000
    hyperparams:
      learning_rate: !!float 1e-3
      buffer_size: 200000
      learning_starts: 1000
      batch_size: 256
      gamma: 0.99
      tau: 0.02
      train_freq: 1
      gradient_steps: 2
      ent_coef: auto_0.001
      use_sde: true
      use_sde_at_warmup: true
      policy_kwargs: {net_arch: [64, 64], log_std_init: -4.0}
    env:
      v_range: [40.0, 40.0]
      accel_prob: 0.0
      observe: [dy_S, dy_T, r, rho_ref]
      delta_max: 0.05
      mu_steps: [0, 2]
      reward_w_dy: 3.0
      reward_w_jerk: 0.0
    eval:
      scenario: nominal
      env: {mu_steps: [0, 2]}
  robust:   # margin-aware: the SAC reference plus the loop loss (see ppo.yml, robust)
    # As PPO's robust preset: the actor is linear in the normalized observation (its mean
    # a = tanh(W o + b); the critics stay 64-64 MLPs), the loop loss added to every 5th actor
    # step (SAC takes 2 per vector step). Steering scale 0.25 rad (log_std_init -4.9 keeps
    # the exploration in radians as -4.0 at 0.1 rad). The step_action term keeps the
    # linearized loop's nominal curvature step within |a| <= 0.4 (target; the checkpoint
    # choice asks <= 0.5), where tanh is within 7.6 % of its linearization: without it
    # (seed 0, 100k steps) the policy steered 0.18 rad into the nominal step (its linear
    # law: |a| = 0.92) and the linearization held only to 65 % of that step; with it
    # (100k steps, 758 s) to 154 %, with every evaluation meeting the loop requirements and
    # the best at 60k steps, hence 60k steps here (the same evaluations up to there).
    # Tried and dropped (seed 0): 0.1 rad (loss every 10th step, 150k steps): loop targets
    # met from 20k steps on, linearization held to 44 %, margins collapsed after 110k
    # (PM < 0 at 120k); the reference's 64-64 ReLU actor with the loss in every 25th actor
    # step (150k steps): worst disk alpha 1.30 and PM 70 deg at its linearization, but
    # ||H|| 10.4 x bound (17) and a linearization that parts from the policy at 0.03 % of
    # the nominal step (a ReLU net is linear only for tiny inputs); delta_max 0.5 with
    # log_std_init -5.6 (100k steps) and no step_action term: the policy steered 0.33 rad
    # into the nominal step, the linearization held to 74 %, and one episode with mu steps
    # peaked at 0.152 m (> 0.15 m).
    n_envs: 4
    steps: !!float 6.0e4
    eval_freq: 10000
    hyperparams:
      learning_rate: !!float 1e-3
      buffer_size: 200000
      learning_starts: 1000
      batch_size: 256
      gamma: 0.99
      tau: 0.02
      train_freq: 1
      gradient_steps: 2
      ent_coef: auto_0.001
      use_sde: true
      use_sde_at_warmup: true
      policy_kwargs: {net_arch: {pi: [], qf: [64, 64]}, log_std_init: -4.9}
    env:
      v_range: [40.0, 40.0]
      accel_prob: 0.0
      observe: [dy_S, dy_T, r, rho_ref]
      delta_max: 0.25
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
                pm_min_deg: 42.0, gm_min_db: 7.5, step_action_max: 0.4}
      requirements: {step_action_max: 0.5}
      mode: augment
      coef: 10.0
      weights: {stability: 10.0, disk: 1.0, damping: 1.0, H: 1.0, phase: 1.0, gain: 1.0,
                step_action: 1.0}
      grad_clip: 0.5
      every: 5
      n_omega: 800
