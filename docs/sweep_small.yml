# A small sweep: 2 algorithms x 3 seeds x 20k steps, against two classical designs.
#   lanekeep sweep docs/sweep_small.yml --out runs/sweep_small --workers 2
# Keys: studies/sweep_spec.py.
algos: [ppo, sac]
presets: [small]
seeds: [0, 1, 2]
steps: 20000
classical: [lqg, vla3]
evaluation:
  scenario: nominal
  episodes: 20
  seed: 0
audit:
  v: [40]
  mu: [0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
  actuator_hz: [5, 10]
