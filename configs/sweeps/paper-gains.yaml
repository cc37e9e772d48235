# The paper scenario (configs/paper.yaml) over its two guidance gains: the phase-keeping gain
# K_v (guidance.phase_gain_1_s; paper 0.005) and the obstacle source strength Q_source
# (guidance.source_strength_m_s; paper 20.4): a 25 x 40 grid, 1000 runs of 500 s.
# sim sweep configs/sweeps/paper-gains.yaml --out runs/paper-gains   (docs/sweeps.md)
name: paper-gains
scenario: ../paper.yaml
seed: 18
chunk_runs: 20
axes:
  - {key: guidance.phase_gain_1_s, linspace: [0.002, 0.014, 25]}
  - {key: guidance.source_strength_m_s, linspace: [16.0, 31.6, 40]}
