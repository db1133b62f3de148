"""swarmpilot's trainer: DTPPO (and MAPPO, and the paper's ablations) on our simulator."""
