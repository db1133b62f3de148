"""swarmpilot's trainer: DTPPO (and MAPPO, and the paper's ablations; train.py) and the
off-policy baselines MADDPG and MARDPG (offpolicy.py) on our simulator."""
