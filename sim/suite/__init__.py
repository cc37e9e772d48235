"""The scenario suite (``sim suite``): every scenario of a folder flown in the kinematic simulator
with each of a set of guidance presets, in parallel processes, and judged against the paper's
criteria and the tighter +-5 deg / 2 m ones (docs/guidance.md section 12)."""
