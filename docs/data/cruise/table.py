"""Prints docs/data/cruise's tables from its summaries: per scene and cruise headroom, drones
arrived, how high above the higher of its start and goal a drone flew (mean over the
policy's ticks, then the range over drones), how far past its cruise ceiling the highest
went, and the shares of setpoints the shield changed; then the unseen cluttered 50% over
five scene seeds (cluttered50/), drones arrived per seed and headroom.

    python docs/data/cruise/table.py > docs/data/cruise/table.md
"""
import json
from pathlib import Path

HERE = Path(__file__).parent
HEADROOM = 1.0  # the `-headroom-1` runs' daemon.cruise_headroom


def load(scene: str, h: str) -> list:
    return json.loads((HERE / f"{scene}-headroom-{h}.json").read_text())["drones"]


def span(xs) -> str:
    return f"{min(xs):.1f} to {max(xs):.1f}"


def shares(drones: list, rule: str) -> str:
    xs = [d["shield"][rule] for d in drones]
    return f"{min(xs):.0%}-{max(xs):.0%}"


print("| scene | headroom | arrived | mean height above start/goal (m) | most past the ceiling (m) "
      "| shield changed | geofence rule |")
print("|---|---|---:|---:|---:|---:|---:|")
for scene in ["urban25", "urban50", "forest50", "cluttered50"]:
    # The higher of each drone's start and goal: its ceiling less the headroom.
    route = [d["cruise_ceiling_m"] - HEADROOM for d in load(scene, "1")]
    for h in ["inf", "1"]:
        dr = load(scene, h)
        above = [d["policy_altitude_m"]["mean"] - r for d, r in zip(dr, route)]
        past = [d["policy_altitude_m"]["max"] - d["cruise_ceiling_m"] for d in dr if d["cruise_ceiling_m"]]
        print(f"| {scene} | {h} | {sum(d['reached_goal'] for d in dr)}/{len(dr)} | {span(above)} "
              f"| {f'{max(past):.2f}' if past else '-'} | {shares(dr, 'changed')} | {shares(dr, 'geofence')} |")


SEEDS = [1, 2, 3, 4, 5]
SWEEP = ["inf", "5", "3", "1"]


def arrived(seed: int, h: str) -> tuple:
    dr = json.loads((HERE / "cluttered50" / f"s{seed}-headroom-{h}.json").read_text())["drones"]
    return sum(d["reached_goal"] for d in dr), len(dr)


print()
print("| cluttered 50%, headroom | " + " | ".join(f"seed {s}" for s in SEEDS) + " | all seeds |")
print("|---|" + "---:|" * (len(SEEDS) + 1))
for h in SWEEP:
    got = [arrived(s, h) for s in SEEDS]
    total = (sum(a for a, _ in got), sum(n for _, n in got))
    print(f"| {h} | " + " | ".join(f"{a}/{n}" for a, n in got) + f" | {total[0]}/{total[1]} |")
