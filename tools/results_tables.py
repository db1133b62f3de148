"""The results page's numbers and plots (tools/reproduce): the paper's columns and tables,
a row's estimate across its seeds, the paper's claims judged on them, and the figures."""
import math
from pathlib import Path

# The paper's six columns, in its order (design.md section 6): each scene at its lower,
# then its higher density.
COLUMNS = [(s, d) for s in ("Scene-I", "Scene-II", "Scene-III") for d in (0.25, 0.5)]

METHODS = ["dtppo", "mappo", "mardpg", "maddpg"]  # the paper's claimed order, best first
ABLATIONS = ["dtppo-nospatial", "dtppo-gru", "dtppo-noresidual"]
TRANSFER = [*METHODS, "shipped-dtppo", "shipped-mappo", "potential-field", "zero", "random"]
ABLATION = ["dtppo", *ABLATIONS]
NON_TRANSFER = ["dtppo-all", "mappo-all", "potential-field", "zero", "random"]
BY_SCENES = [("1 (Scene-I)", "dtppo-forest"), ("2 (Scene-I + II)", "dtppo"), ("3 (all)", "dtppo-all")]

# The paper's tables (design.md section 6), in COLUMNS order.
PAPER_TRANSFER = {
    "episode_return": {"DTPPO": [256.19, 243.53, 239.26, 227.80, 231.26, 214.55],
                       "MAPPO": [168.39, 151.58, 196.85, 148.57, 166.43, 134.90],
                       "MARDPG (Ind-)": [95.45, 84.37, 105.75, 86.03, 92.32, 77.69],
                       "MADDPG": [66.21, 58.48, 76.51, 56.42, 87.43, 65.83]},
    "collision_penalty": {"DTPPO": [1.20, 1.61, 1.20, 2.56, 4.42, 5.58],
                          "MAPPO": [2.59, 4.60, 3.24, 5.80, 4.80, 7.45]},
    "free_space": {"DTPPO": [4.65, 3.97, 5.17, 4.56, 3.41, 3.25],
                   "MAPPO": [3.86, 3.05, 3.02, 4.80, 2.13, 1.98]},
}
METRICS = [("episode_return", "average transfer reward", 1.0, 1),
           ("collision_penalty", "average collision penalty (lower is better)", 1.0, 2),
           ("free_space", "average free-space reward", 1.0, 2),
           ("success_rate", "success rate %", 100.0, 0),
           ("obstacle_collision_rate", "drone-obstacle collision rate % (any contact in the episode)", 100.0, 0),
           ("drone_collision_rate", "drone-drone collision rate %", 100.0, 0)]

# Two-sided 95% quantiles of Student's t by degrees of freedom.
T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


def cell(report: dict, scene: str, density: float) -> dict:
    for c in report["cells"]:
        if c["paper_label"] == scene and abs(c["density"] - density) < 1e-6:
            return c["summary"]
    raise KeyError((scene, density))


def estimate(data: list, metric: str, column: tuple) -> dict:
    """A row's estimate of `metric` in one column: with several seeds, the mean over seeds
    and a 95% t-interval across them; with one, that model's interval over episodes."""
    per = [cell(d["report"], *column)[metric] for d in data]
    if len(per) == 1:
        return {**per[0], "seeds": 1}
    means = [e["mean"] for e in per]
    if any(m is None or not math.isfinite(m) for m in means):
        return {"mean": None, "ci95": None, "n": 0, "seeds": len(per)}
    m = sum(means) / len(means)
    sd = math.sqrt(sum((x - m) ** 2 for x in means) / (len(means) - 1))
    return {"mean": m, "ci95": T95.get(len(means) - 1, 1.96) * sd / math.sqrt(len(means)), "n": len(means),
            "seeds": len(per)}


def fmt(est: dict, scale: float, digits: int) -> str:
    if est["n"] == 0 or est["mean"] is None or not math.isfinite(est["mean"]):
        return "-"
    if est["ci95"] is None or not math.isfinite(est["ci95"]):
        return f"{est['mean'] * scale:.{digits}f}"
    return f"{est['mean'] * scale:.{digits}f} ± {est['ci95'] * scale:.{digits}f}"


def bounds(e: dict) -> tuple:
    ci = e["ci95"] if e["ci95"] is not None and math.isfinite(e["ci95"]) else 0.0
    return e["mean"] - ci, e["mean"] + ci


def above(a: dict, b: dict) -> str:
    """'yes' when a's interval lies wholly above b's, 'mean only' when only a's mean is
    higher, 'no' otherwise (the intervals are 95% ones: not a test at 5%)."""
    if a["mean"] is None or b["mean"] is None:
        return "-"
    if bounds(a)[0] > bounds(b)[1]:
        return "yes"
    return "mean only" if a["mean"] > b["mean"] else "no"


def verdict(marks: list) -> str:
    yes = sum(m == "yes" for m in marks)
    loose = sum(m == "mean only" for m in marks)
    if yes == len(marks):
        return "**reproduced**"
    if yes + loose == len(marks):
        return "**reproduced in the means only**"
    return f"**not reproduced** ({yes} of {len(marks)} columns clearly, {loose} in the means only)"


def claims(data: dict, labels: dict) -> list:
    """Each of the paper's claims, judged on our data column by column."""
    ret = lambda n, c: estimate(data[n], "episode_return", c)  # noqa: E731
    head = "| claim | " + " | ".join(f"{s} {d * 100:.0f}%" for s, d in COLUMNS) + " | verdict |"
    out = [head, "|---|" + "---:|" * len(COLUMNS) + "---|"]

    def line(claim, marks):
        """`marks` per column; "" where the claim says nothing about a column."""
        out.append(f"| {claim} | " + " | ".join(marks) + f" | {verdict([m for m in marks if m])} |")

    for hi, lo in zip(METHODS, METHODS[1:]):
        if hi in data and lo in data:
            line(f"{labels[hi]} > {labels[lo]} (transfer reward)", [above(ret(hi, c), ret(lo, c)) for c in COLUMNS])
    for ab in ABLATIONS:
        if "dtppo" in data and ab in data:
            line(f"DTPPO > {labels[ab]}", [above(ret("dtppo", c), ret(ab, c)) for c in COLUMNS])
    for everything, transfer in (("dtppo-all", "dtppo"), ("mappo-all", "mappo")):
        if everything in data and transfer in data:
            line(f"{labels[everything]} > {labels[transfer]} on the unseen Scene-III (the transfer drop)",
                 [above(ret(everything, c), ret(transfer, c)) if c[0] == "Scene-III" else "" for c in COLUMNS])
    if len(out) == 2:
        out = ["No claim can be judged yet: each compares two rows trained here, and the rows above "
               "marked *not yet* are still training (`tools/reproduce` resumes them)."]
    out.append("")
    if "dtppo" in data and "mappo" in data:
        ours = [ret("dtppo", c)["mean"] / ret("mappo", c)["mean"] if ret("mappo", c)["mean"] else float("nan")
                for c in COLUMNS]
        paper = [a / b for a, b in zip(PAPER_TRANSFER["episode_return"]["DTPPO"], PAPER_TRANSFER["episode_return"]["MAPPO"])]
        out += ["DTPPO's margin over MAPPO (transfer reward, DTPPO / MAPPO per column): ours "
                + ", ".join(f"{r:.2f}" for r in ours) + "; the paper's " + ", ".join(f"{r:.2f}" for r in paper) + ".", ""]
    for pair in (("dtppo", "dtppo-all"), ("mappo", "mappo-all")):
        if all(n in data for n in pair):
            drops = [100 * (ret(pair[1], c)["mean"] - ret(pair[0], c)["mean"]) / abs(ret(pair[1], c)["mean"])
                     for c in COLUMNS if c[0] == "Scene-III"]
            out += [f"Transfer drop of {labels[pair[0]]} on Scene-III 25% / 50% (trained on I + II against on all "
                    f"three): {drops[0]:+.1f}% / {drops[1]:+.1f}% (the paper: a few percent).", ""]
    return out


def table(names: list, data: dict, labels: dict, metric: str, scale: float, digits: int, paper: dict | None) -> list:
    head = "| policy | " + " | ".join(f"{s} {d * 100:.0f}%" for s, d in COLUMNS) + " |"
    lines = [head, "|---|" + "---:|" * len(COLUMNS)]
    for n in names:
        if n in data:
            vals = [fmt(estimate(data[n], metric, c), scale, digits) for c in COLUMNS]
            lines.append(f"| {labels[n]} | " + " | ".join(vals) + " |")
    for method, vals in (paper or {}).items():
        lines.append(f"| *paper: {method}* | " + " | ".join(f"*{v:.2f}*" for v in vals) + " |")
    return lines


def plots(data: dict, labels: dict, curves: dict, folder: Path) -> list:
    """The transfer table's bar charts and the learning curves, as PNGs in `folder`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    made = []
    names = [n for n in TRANSFER if n in data]
    for metric, title, scale, _ in METRICS[:4]:
        fig, ax = plt.subplots(figsize=(11, 4))
        w = 0.8 / max(1, len(names))
        for i, n in enumerate(names):
            est = [estimate(data[n], metric, c) for c in COLUMNS]
            num = lambda x: float("nan") if x is None else x * scale  # noqa: E731
            ax.bar(np.arange(6) + i * w, [num(e["mean"]) for e in est], w, yerr=[num(e["ci95"]) for e in est],
                   label=labels[n], capsize=2)
        ax.set_xticks(np.arange(6) + 0.4 - w / 2, [f"{s}\n{d * 100:.0f}%" for s, d in COLUMNS])
        ax.set_title(f"Transfer table: {title}")
        ax.legend(fontsize=7, ncol=3)
        fig.tight_layout()
        path = folder / f"transfer-{metric}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        made.append(path)
    fig, ax = plt.subplots(figsize=(8, 4))
    for name, points in curves.items():
        if points:
            ax.plot([p[0] for p in points], [p[1] for p in points], label=name, lw=1)
    ax.set_xlabel("agent-steps")
    ax.set_ylabel("training success rate")
    ax.set_title("Learning curves (stochastic actions, training scenes)")
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    path = folder / "learning-curves.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    made.append(path)
    return made
