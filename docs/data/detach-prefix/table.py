"""Prints docs/data/detach-prefix's table from its progress.csv files: training success rate
(stochastic actions, the last 400 episodes) and update samples/s at every 82k agent-steps,
per seed, with and without --detach-prefix.

    python docs/data/detach-prefix/table.py > docs/data/detach-prefix/table.md
"""
import csv
from pathlib import Path

HERE = Path(__file__).parent
SEEDS = sorted(int(p.stem.split("-s")[1]) for p in HERE.glob("full-s*.csv"))
runs = {(v, s): list(csv.DictReader(open(HERE / f"{v}-s{s}.csv"))) for v in ("full", "detach") for s in SEEDS}
print("| agent-steps | " + " | ".join(f"success, {v}, seed {s}" for v, s in runs) + " |")
print("|---:|" + "---:|" * len(runs))
n = min(len(r) for r in runs.values())
for i in [*range(9, n - 1, 10), n - 1]:
    step = runs["full", SEEDS[0]][i]["global_step"]
    print(f"| {int(step):,} | " + " | ".join(f"{float(r[i]['success_rate']):.3f}" for r in runs.values()) + " |")
upd = {k: sorted(float(x["update_sps"]) for x in r[1:]) for k, r in runs.items()}
print()
print("| | " + " | ".join(f"{v}, seed {s}" for v, s in runs) + " |")
print("|---|" + "---:|" * len(runs))
print("| median update samples/s | " + " | ".join(f"{u[len(u) // 2]:,.0f}" for u in upd.values()) + " |")
