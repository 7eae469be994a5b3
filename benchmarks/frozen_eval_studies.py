"""The studies of ``bench_frozen_eval.py report``: paired tests, the reality-gap sweep, the
self-weight study and the exploration / training-distribution study, from the part files of
finished runs (imported by that script)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

REAL_CELLS = ("real/cubes", "real/cylinders", "real/novel")
ALL_CELLS = REAL_CELLS + ("sim/cubes", "sim/cylinders", "sim/novel")
REAL = "csar real (frozen)"
SIM0 = "csar sim0 (frozen)"
#: the reality gaps of the sweep; 1 is the default cell (variants "default" and "sim_to_real")
GAPS = ("0", "0.5", "1", "2")
#: (sim agents N, the real robot's own weight w in W, variant); Metropolis on a star gives
#: w = 1 / (N + 1): the first three rows are the Metropolis runs of the num_sim study
SELF_WEIGHT_ROWS = (
    (1, 0.5, "num_sim_1"), (3, 0.25, "default"), (5, 0.167, "num_sim_5"),
    (1, 0.25, "num_sim_1_w0.25"), (5, 0.25, "num_sim_5_w0.25"),
    (3, 0.5, "num_sim_3_w0.5"), (3, 0.167, "num_sim_3_w0.167"),
)
#: (question, variant, baseline variant): each pair differs in one factor only
SELF_WEIGHT_CONTRASTS = (
    ("N 1 vs 3, w fixed at 0.25", "num_sim_1_w0.25", "default"),
    ("N 5 vs 3, w fixed at 0.25", "num_sim_5_w0.25", "default"),
    ("N 1 vs 3, w fixed at 0.5", "num_sim_1", "num_sim_3_w0.5"),
    ("N 5 vs 3, w fixed at 0.167", "num_sim_5", "num_sim_3_w0.167"),
    ("w 0.5 vs 0.25, N fixed at 3", "num_sim_3_w0.5", "default"),
    ("w 0.167 vs 0.25, N fixed at 3", "num_sim_3_w0.167", "default"),
    ("w 0.5 vs 0.25, N fixed at 1", "num_sim_1", "num_sim_1_w0.25"),
    ("w 0.167 vs 0.25, N fixed at 5", "num_sim_5", "num_sim_5_w0.25"),
)


#: (variant, what differs from the default, its pre-trained start: a variant whose runs hold
#: it (``--policies ...,pretrained``: "default", or the variant itself), else a part file;
#: None: not evaluated); the exploration and training-distribution study
EXPLORATION_ROWS = (
    ("default", "uniform exploration (the default)", "default"),
    ("local_0.5", "half the epsilon picks local, every agent", "start-0.5-local0.5"),
    ("local_1.0", "every epsilon pick local, every agent", "start-0.5-local1.0"),
    ("local_sims", "sims: every epsilon pick local; real robot: uniform", "start-0.5-local1.0"),
    ("local_1.0_w0.55", "local_1.0, each sim keeps 0.85 of itself (w = 0.55)",
     "start-0.5-local1.0"),
    ("local_1.0_fp", "local_1.0, sim tops drawn 1.0-1.5x per scene (pre-training too)", None),
    ("local_0.5_sims_hard", "sims: half local, CSAR on 3 L-shapes + 2 stepped blocks of 10; "
     "real: uniform", "start-0.5-local0.5"),
    ("local_0.5_sims_hard_w0.55", "local_0.5_sims_hard, each sim keeps 0.85 of itself "
     "(w = 0.55)", "start-0.5-local0.5"),
    ("topology_empty", "no consensus (every agent alone from the same start)", "default"),
    ("dense1", "sims: dense ground-truth reward maps, weight 1 (pre-training too)",
     "start-0.5-dense1"),
    ("dense1_fp", "dense1, sim tops drawn 1.0-1.5x per scene (pre-training too)",
     "start-0.5-dense1_fp"),
    ("realcup", "sims and pre-training with the real cell's cup (13 mm rim, 1.5 mm, 12 deg)",
     None),
    ("realcup_dense1_fp", "realcup and dense1_fp together", None),
    ("real_mixed", "the real robot trains on mixed objects, not cubes only (its novel cell "
     "then holds kinds it picked, in other scenes)", "default"),
    ("clearance", "sims and pre-training paid by the rim's play on the top (reward=clearance)",
     "start-0.5-clearance"),
    ("refine16", "a full-resolution Q-map refinement (net.refine_width=16), pre-training too",
     "start-0.5-refine16"),
    ("refine16_grow", "refine16 grown on the default's start (pretrain.net.refine_width=0)",
     "default"),
    ("dense1_refine16_grow", "refine16_grow, and dense ground-truth labels for CSAR's sims",
     "default"),
    ("refined_default", "refine16_grow with the refinement's initial weights from a fixed seed "
     "(equal in every agent)", "default"),
    ("twin", "sims and pre-training at the real cell's sizes (6.5 cm cubes, tops 1.5x) with "
     "its cup: the real cell's geometry, the sim's looks", "twin"),
    ("twin_sims", "twin for CSAR's sims only, on the default's start "
     "(+pretrain.env_sim.seal=null ...)", "default"),
    ("sims_lr3e-4", "the sims learn at lr 3e-4 during CSAR, the real agent at 1e-3 "
     "(real_agent.lr; same start)", "default"),
)
EXPLORATION_CELLS = ("real/novel", "sim/cubes", "sim/cylinders", "sim/novel")


def _sim0_minus_start(ps: list, start: dict) -> dict:
    """Per sim cell: sim0 of each run minus the runs' pre-trained start (mean, worst seed and
    how many seeds end below it)."""
    out = {}
    for c in EXPLORATION_CELLS[1:]:
        if c not in start:
            continue
        d = [p["results"][SIM0][c]["success"] - start[c]["success"] for p in ps
             if SIM0 in p["results"] and c in p["results"][SIM0]]
        if d:
            out[c] = {"mean": float(np.mean(d)), "worst": float(np.min(d)),
                      "seeds_below": int(sum(x < 0 for x in d)), "n": len(d)}
    return out


def recipe_sim0_vs_start(variants: dict, parts: dict) -> dict:
    """For each ``recipe_*`` variant: sim0 minus its pre-trained start (the part
    ``start-<level>-recipe``, the same machine's pre-training at the runs' level)."""
    out = {}
    for key, ps in variants.items():
        if not key.startswith("recipe_") or not any(SIM0 in p["results"] for p in ps):
            continue
        level = float(ps[0]["pretrained"]["level"])
        start = next(iter(parts.get(f"start-{level:.1f}-recipe", {}).get("results", {})
                          .values()), {})
        if start:
            out[key] = {"level": level, "start": {c: start[c]["success"] for c in ALL_CELLS
                                                  if c in start},
                        "sim0_minus_start": _sim0_minus_start(ps, start)}
    return out


def format_recipe_sim0_vs_start(study: dict) -> str:
    """Markdown: sim0 minus its start per sim cell (mean, worst seed, seeds below it)."""
    cells = EXPLORATION_CELLS[1:]
    lines = ["| variant | start level | " + " | ".join(f"sim0 minus start: {c}" for c in cells)
             + " |", "|---|---|" + "---|" * len(cells)]
    for key, row in study.items():
        d = row["sim0_minus_start"]
        lines.append(f"| {key} | {row['level']:g} | " + " | ".join(
            f"{d[c]['mean']:+.2f} (worst {d[c]['worst']:+.2f}; {d[c]['seeds_below']} of "
            f"{d[c]['n']} below)" if c in d else "" for c in cells) + " |")
    return "\n".join(lines)


def exploration_study(variants: dict, parts: dict) -> dict:
    """Per variant of :data:`EXPLORATION_ROWS`: the frozen real agent on the real cells and
    sim0 on the sim cells (mean and worst seed), its pre-trained start, the real agent minus
    the default's and sim0 minus its own start (paired by seed where both exist)."""
    def start_in_runs(variant):
        return next((p["results"]["pre-trained start"] for p in variants.get(variant, [])
                     if "pre-trained start" in p["results"]), {})

    rows = []
    for key, what, start_part in EXPLORATION_ROWS:
        ps = variants.get(key)
        if not ps:
            continue
        start = start_in_runs(start_part) if start_part in variants else next(
            iter(parts.get(start_part, {}).get("results", {}).values()), {})
        sim0_vs_start = _sim0_minus_start(ps, start)
        rows.append({
            "variant": key, "what": what, "seeds": sorted(p["seed"] for p in ps),
            "real": {c: over_seeds(ps, REAL, c) for c in REAL_CELLS},
            "sim0": {c: over_seeds(ps, SIM0, c) for c in ALL_CELLS},
            "start": {c: start[c]["success"] for c in ALL_CELLS if c in start},
            "real_minus_default": {} if key == "default" else _pair(variants, key, "default"),
            "sim0_minus_default": {} if key == "default" else _pair(variants, key, "default",
                                                                    SIM0),
            "sim0_minus_start": sim0_vs_start,
        })
    return {"rows": rows}


def format_exploration(study: dict) -> str:
    """The study as two markdown tables: the frozen agents, and the paired contrasts."""
    def mw(v):
        return "—" if not v else f"{v['mean']:.2f} ({v['min']:.2f})"

    head = ("| variant | seeds | real agent: real/novel | sim0: sim/cubes | sim/cylinders | "
            "sim/novel | start: real/novel | sim/cubes | sim/cylinders | sim/novel |")
    lines = [head, "|---" * 10 + "|"]
    for r in study["rows"]:
        start = [r["start"].get(c) for c in EXPLORATION_CELLS]
        lines.append(f"| {r['variant']}: {r['what']} | {len(r['seeds'])} | "
                     f"{mw(r['real']['real/novel'])} | "
                     + " | ".join(mw(r["sim0"][c]) for c in EXPLORATION_CELLS[1:]) + " | "
                     + " | ".join("—" if v is None else f"{v:.2f}" for v in start) + " |")
    lines += ["", "| variant | real agent minus default: real/novel | sim0 minus default: "
              "sim/cylinders | sim/novel | sim0 minus its start: sim/cubes | sim/cylinders | "
              "sim/novel |", "|---" * 7 + "|"]

    def ci(d, c):
        v = d.get(c)
        return "—" if not v else f"{v['diff']:+.2f} [{v['ci95'][0]:+.2f}, {v['ci95'][1]:+.2f}]"

    for r in study["rows"]:
        own = r["sim0_minus_start"]
        lines.append(f"| {r['variant']} | {ci(r['real_minus_default'], 'real/novel')} | "
                     f"{ci(r['sim0_minus_default'], 'sim/cylinders')} | "
                     f"{ci(r['sim0_minus_default'], 'sim/novel')} | " + " | ".join(
                         "—" if c not in own else
                         f"{own[c]['mean']:+.2f} ({own[c]['seeds_below']} of {own[c]['n']} "
                         "below)" for c in EXPLORATION_CELLS[1:]) + " |")
    return "\n".join(lines)


def gap_variant(gap: str, sim_to_real: bool = False) -> str:
    """The variant name of a reality-gap run (gap 1 is the default cell)."""
    if gap == "1":
        return "sim_to_real" if sim_to_real else "default"
    return f"gap_{gap}" + ("_sim_to_real" if sim_to_real else "")


def paired_differences(variants: dict, *, policy: str = REAL, baseline: str = "default",
                       only: tuple[str, ...] | None = None, n_boot: int = 10_000) -> dict:
    """Each variant minus ``baseline``, per cell, paired by seed (same seeds, same scenes).

    The 95 % interval is a bootstrap over the paired seeds (resampling seeds; the picks within a
    seed are correlated, so the seed is the unit).
    """
    rng = np.random.default_rng(0)
    base = {p["seed"]: p["results"][policy] for p in variants.get(baseline, [])
            if policy in p["results"]}
    out = {}
    for key, ps in variants.items():
        if key == baseline or (only is not None and key not in only):
            continue
        other = {p["seed"]: p["results"][policy] for p in ps if policy in p["results"]}
        seeds = sorted(set(base) & set(other))
        if not seeds:
            continue
        cells = {}
        for c in base[seeds[0]]:
            if not all(c in other[s] and c in base[s] for s in seeds):
                continue
            d = np.array([other[s][c]["success"] - base[s][c]["success"] for s in seeds])
            boot = d[rng.integers(0, len(d), (n_boot, len(d)))].mean(1)
            cells[c] = {"diff": float(d.mean()), "ci95": [float(np.quantile(boot, 0.025)),
                                                          float(np.quantile(boot, 0.975))],
                        "per_seed": d.round(3).tolist(), "seeds": seeds}
        out[f"{key} minus {baseline} ({policy})"] = cells
    return out


def format_recipe_pairs(paired: dict) -> str:
    """Markdown table of ``{policy: paired_differences(...)}``: each variant minus its baseline
    per cell, 95 % bootstrap interval over the paired seeds."""
    cells = ALL_CELLS
    lines = ["| variant (policy) | " + " | ".join(cells) + " | seeds |",
             "|---|" + "---|" * (len(cells) + 1)]
    for by_variant in paired.values():
        for name, diffs in by_variant.items():
            seeds = next(iter(diffs.values()), {}).get("seeds", [])
            lines.append(f"| {name} | " + " | ".join(
                f"{diffs[c]['diff']:+.2f} [{diffs[c]['ci95'][0]:+.2f}, {diffs[c]['ci95'][1]:+.2f}]"
                if c in diffs else "" for c in cells) + f" | {len(seeds)} |")
    return "\n".join(lines)


def over_seeds(ps: list, policy: str, cell: str) -> dict | None:
    """Mean, worst and best seed of ``policy``'s success on ``cell`` over the runs ``ps``."""
    vals = [(p["seed"], p["results"][policy][cell]["success"]) for p in ps
            if cell in p["results"].get(policy, {})]
    if not vals:
        return None
    s = np.array([v for _, v in vals])
    return {"mean": float(s.mean()), "min": float(s.min()), "max": float(s.max()),
            "seeds": [k for k, _ in vals]}


def _pair(variants: dict, variant: str, baseline: str, policy: str = REAL) -> dict:
    sub = {variant: variants.get(variant, []), baseline: variants.get(baseline, [])}
    return next(iter(paired_differences(sub, policy=policy, baseline=baseline).values()), {})


def reality_gap_sweep(variants: dict, parts: dict) -> dict:
    """Per gap: baselines, the pre-trained start, CSAR and sim-to-real (frozen real agent, mean
    and worst seed) and CSAR minus sim-to-real paired by seed, on the real cells."""
    out = {}
    for gap in GAPS:
        csar, s2r = gap_variant(gap), gap_variant(gap, sim_to_real=True)
        if not variants.get(csar) or not variants.get(s2r):
            continue
        base = parts.get("baselines" if gap == "1" else f"baselines-gap_{gap}", {}).get("results")
        start = next((p["results"]["pre-trained start"] for p in variants[csar]
                      if "pre-trained start" in p["results"]), {})
        diff = _pair(variants, csar, s2r)
        cells = {}
        for c in REAL_CELLS:
            row = {"csar": over_seeds(variants[csar], REAL, c),
                   "sim_to_real": over_seeds(variants[s2r], REAL, c),
                   "csar minus sim_to_real": diff.get(c)}
            if c in start:
                row["pre-trained start"] = start[c]["success"]
            for b in ("heuristic", "oracle"):
                if base and c in base.get(b, {}):
                    row[b] = base[b][c]["success"]
            cells[c] = row
        out[gap] = {
            "cells": cells,
            "online_steps_to_80": {k: [p["online_steps_to_threshold"].get("real")
                                       for p in variants[k]] for k in (csar, s2r)},
            "frozen_steps_to_80_real_cubes": {
                k: [p["frozen_eval"]["steps_to_threshold"]["real"].get("real/cubes")
                    for p in variants[k]] for k in (csar, s2r)},
        }
    return out


def self_weight_study(variants: dict) -> dict:
    """The (N, w) grid (frozen real and sim0 agents, mean and worst seed) and the one-factor
    contrasts, paired by seed."""
    grid = []
    for n, w, key in SELF_WEIGHT_ROWS:
        if not variants.get(key):
            continue
        grid.append({"num_sim": n, "real_self_weight": w, "variant": key,
                     "metropolis": abs(w - 1 / (n + 1)) < 1e-3,
                     "real": {c: over_seeds(variants[key], REAL, c) for c in ALL_CELLS},
                     "sim0": {c: over_seeds(variants[key], SIM0, c) for c in ALL_CELLS}})
    contrasts = {}
    for question, key, base in SELF_WEIGHT_CONTRASTS:
        if variants.get(key) and variants.get(base):
            contrasts[question] = {"variant": key, "baseline": base,
                                   "real": _pair(variants, key, base, REAL),
                                   "sim0": _pair(variants, key, base, SIM0)}
    return {"grid": grid, "contrasts": contrasts}


def format_by_kind(by_kind: dict) -> str:
    """policy x cell rows, one column per object kind: sealable / objects."""
    kinds = sorted({k for cells in by_kind.values() for row in cells.values() for k in row})
    lines = ["| policy | cell | " + " | ".join(kinds) + " |", "|---" * (2 + len(kinds)) + "|"]
    for pol, cells in by_kind.items():
        for cell, row in cells.items():
            lines.append(f"| {pol} | {cell} | " + " | ".join(
                f"{row[k]['rate']:.2f} ({row[k]['sealable']}/{row[k]['objects']})" if k in row
                else "—" for k in kinds) + " |")
    return "\n".join(lines)


def format_gap_sweep(sweep: dict) -> str:
    lines = ["| gap | cell | heuristic | pre-trained start | sim-to-real | CSAR | "
             "CSAR − sim-to-real [95 % CI] |", "|---|---|---|---|---|---|---|"]

    def mw(v):
        return "—" if not v else f"{v['mean']:.2f} ({v['min']:.2f})"

    for gap, g in sweep.items():
        for c, r in g["cells"].items():
            d = r.get("csar minus sim_to_real")
            ds = "—" if not d else (f"{d['diff']:+.2f} [{d['ci95'][0]:+.2f}, {d['ci95'][1]:+.2f}]"
                                    f", {len(d['seeds'])} seeds")
            lines.append(f"| {gap} | {c} | {r.get('heuristic', float('nan')):.2f} | "
                         f"{r.get('pre-trained start', float('nan')):.2f} | "
                         f"{mw(r['sim_to_real'])} | {mw(r['csar'])} | {ds} |")
    return "\n".join(lines)


def format_self_weight(study: dict) -> str:
    cells = ("real/cubes", "real/cylinders", "real/novel", "sim/cylinders", "sim/novel")
    lines = ["| N | w (real's own) | a sim's own | real agent: " + " | ".join(cells[:3])
             + " | sim0: " + " | ".join(cells[3:]) + " |", "|---" * (3 + len(cells)) + "|"]
    for row in study["grid"]:
        vals = [row["real"][c] for c in cells[:3]] + [row["sim0"][c] for c in cells[3:]]
        sim_own = 1 - (1 - row["real_self_weight"]) / row["num_sim"]
        lines.append(f"| {row['num_sim']} | {row['real_self_weight']:.3g}"
                     + ("*" if row["metropolis"] else "") + f" | {sim_own:.2f} | "
                     + " | ".join("—" if v is None else f"{v['mean']:.2f} ({v['min']:.2f})"
                                  for v in vals) + " |")
    lines += ["", "| contrast (paired by seed) | real agent: " + " | ".join(cells[:3])
              + " | sim0: " + " | ".join(cells[3:]) + " |", "|---" * (1 + len(cells)) + "|"]
    for q, con in study["contrasts"].items():
        vals = [con["real"].get(c) for c in cells[:3]] + [con["sim0"].get(c) for c in cells[3:]]
        lines.append(f"| {q} | " + " | ".join(
            "—" if v is None else f"{v['diff']:+.2f} [{v['ci95'][0]:+.2f}, {v['ci95'][1]:+.2f}]"
            for v in vals) + " |")
    return "\n".join(lines)


def plot_gap_sweep(sweep: dict, path: Path) -> Path:
    """Frozen real success against the reality gap, one panel per real cell."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gaps = [g for g in sweep]
    x = np.array([float(g) for g in gaps])
    fig, axes = plt.subplots(1, len(REAL_CELLS), figsize=(12, 3.6), dpi=110, sharey=True)
    for ax, c in zip(axes, REAL_CELLS, strict=True):
        for key, label, style in (("csar", "CSAR (sim and real)", "-o"),
                                  ("sim_to_real", "sim-to-real (real alone)", "-s")):
            m = np.array([sweep[g]["cells"][c][key]["mean"] for g in gaps])
            lo = np.array([sweep[g]["cells"][c][key]["min"] for g in gaps])
            hi = np.array([sweep[g]["cells"][c][key]["max"] for g in gaps])
            (line,) = ax.plot(x, m, style, label=label)
            ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.15)
        for key, label, style in (("heuristic", "depth heuristic", "k--"),
                                  ("pre-trained start", "pre-trained start", ":")):
            y = [sweep[g]["cells"][c].get(key, np.nan) for g in gaps]
            ax.plot(x, y, style, label=label)
        ax.axhline(0.8, color="grey", lw=0.6)
        ax.set(title=c, xlabel="reality gap (RealityGap.scale)", ylim=(0, 1.05), xticks=x)
    axes[0].set_ylabel("frozen greedy success")
    axes[-1].legend(fontsize=7, loc="lower left")
    fig.suptitle("mean over seeds; bands: worst to best seed", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_self_weight(study: dict, path: Path) -> Path:
    """Success against N for each fixed real self-weight w, and along Metropolis' 1/(N+1)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("real", "real/cylinders"), ("real", "real/novel"), ("sim0", "sim/cylinders"),
              ("sim0", "sim/novel"))
    fig, axes = plt.subplots(1, len(panels), figsize=(13, 3.4), dpi=110, sharey=True)
    grid = study["grid"]
    series = {"Metropolis w = 1/(N+1)": [r for r in grid if r["metropolis"]]}
    for w in sorted({r["real_self_weight"] for r in grid}):
        series[f"w = {w:.3g}"] = [r for r in grid if r["real_self_weight"] == w]
    for ax, (agent, c) in zip(axes, panels, strict=True):
        for label, rows in series.items():
            rows = sorted((r for r in rows if r[agent][c]), key=lambda r: r["num_sim"])
            if len(rows) < 2 and not label.startswith("Metropolis"):
                continue
            ax.plot([r["num_sim"] for r in rows], [r[agent][c]["mean"] for r in rows],
                    "-o" if label.startswith("Metropolis") else "--.", label=label)
        ax.set(title=f"{agent} agent, {c}", xlabel="sim agents N", xticks=[1, 3, 5],
               ylim=(0, 1.05))
    axes[0].set_ylabel("frozen greedy success (mean over seeds)")
    axes[-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def gap_parts_study(parts: dict) -> dict:
    """``gap-parts`` part files merged: per run set (the variant in the run folders' names,
    ``seed0-default`` -> ``default``) and component switched off, the real novel success of
    each frozen run and of the heuristic, and the runs' mean."""
    rows: dict[str, dict] = {}
    for part in parts.values():
        for gap_part, res in part["results"].items():
            heuristic = res.get("heuristic", {}).get("real/novel", {}).get("success")
            for pol, cells in res.items():
                if pol == "heuristic":
                    continue
                run = pol.split(",")[-1].strip()
                variant = run.split("-", 1)[1] if "-" in run else run
                row = rows.setdefault(f"{variant}: {gap_part}",
                                      {"runs": {}, "heuristic": heuristic})
                row["runs"][run.split("-", 1)[0]] = cells["real/novel"]["success"]
    for row in rows.values():
        row["mean"] = float(np.mean(list(row["runs"].values()))) if row["runs"] else None
    return rows


def format_gap_parts(rows: dict) -> str:
    """One line per component switched off: the runs, their mean, the heuristic."""
    runs = sorted({r for row in rows.values() for r in row["runs"]})
    lines = ["| runs: real cell (real novel) | " + " | ".join(runs) + " | mean | heuristic |",
             "|---" * (len(runs) + 3) + "|"]
    for name, row in rows.items():
        cells = [f"{row['runs'][r]:.2f}" if r in row["runs"] else "—" for r in runs]
        lines.append(f"| {name} | " + " | ".join(cells)
                     + f" | {row['mean']:.2f} | {row['heuristic']:.2f} |")
    return "\n".join(lines)


def format_misses(parts: dict) -> str:
    """``misses`` parts as one markdown table: per policy and object kind, the picks, the
    failures, how many repeat a failed pixel, how many lie within one pixel of a cell the cup
    seals on (that object), and the mean rim play (mm) of the successful picks."""
    lines = ["| cell | policy | kind | picks | failures | repeats | within 1 px of a seal | "
             "play of the successes (mm) |", "|---" * 8 + "|"]
    for key, part in sorted(parts.items()):
        cell = key.removeprefix("misses-").split("-default")[0]
        for pol, res in part["results"].items():
            for kind, k in res["by_kind"].items():
                lines.append(f"| {cell} | {pol} | {kind} | {k['picks']} | {k['failures']} | "
                             f"{k['failures_repeated']} | {k['failures_within_1px_of_sealable']} "
                             f"| {k['success_play_mm_mean']:.1f} |")
    return "\n".join(lines)


def seal_study(seal_parts: dict) -> dict:
    """Per part of ``bench_frozen_eval.py seal`` (one held-out stream each): the frozen real
    agents with and without the seal filter, mean and worst over the runs, per cell, the
    heuristic on the same scenes, and the first-pick agreement with the heuristic."""
    out = {}
    for name, part in seal_parts.items():
        res = part["results"]
        groups: dict[str, list[dict]] = {}
        for pol, row in res.items():
            if pol != "heuristic":  # the runs' agents (", <run>" last) and the random net
                label = pol.rsplit(", ", 1)[0] if pol.startswith("csar ") else pol
                groups.setdefault(label, []).append(row)
        rows = {}
        for label, rs in groups.items():
            rows[label] = {c: {"mean": float(np.mean([r[c]["success"] for r in rs])),
                               "min": float(np.min([r[c]["success"] for r in rs])),
                               "n": len(rs)} for c in rs[0]}
        out[name] = {"seed_stream": part.get("seed_stream", 0), "rows": rows,
                     "heuristic": {c: v["success"] for c, v in res.get("heuristic", {}).items()},
                     "agreement_with_heuristic": part.get("agreement_with_heuristic", {}),
                     "command": part.get("command")}
    return out


def format_seal(study: dict) -> str:
    """The seal-filter study as markdown: one table per held-out stream, then the agreement."""
    lines = []
    for name, s in study.items():
        cells = list(next(iter(s["rows"].values()))) if s["rows"] else []
        lines += [f"{name} (held-out stream {s['seed_stream']}): mean (worst) over runs", "",
                  "| policy | " + " | ".join(cells) + " |", "|---" * (len(cells) + 1) + "|"]
        for label, row in s["rows"].items():
            lines.append(f"| {label} | " + " | ".join(
                f"{row[c]['mean']:.2f} ({row[c]['min']:.2f})" for c in cells) + " |")
        if s["heuristic"]:
            lines.append("| heuristic (same scenes) | " + " | ".join(
                f"{s['heuristic'].get(c, float('nan')):.2f}" for c in cells) + " |")
        agree = s["agreement_with_heuristic"]
        if agree:
            lines += ["", "First pick of each scene, seal-filtered agent: share on the "
                      "heuristic's cell / its object / the unfiltered net's cell; scenes where "
                      "no cell had the room asked for", "",
                      "| cell | margin | heuristic's cell | heuristic's object | unfiltered "
                      "net's cell | no cell with room |", "|---" * 6 + "|"]
            for cell, by_margin in agree.items():
                for margin, a in by_margin.items():
                    lines.append(f"| {cell} | {margin} | {a['heuristic_cell']:.2f} | "
                                 f"{a['heuristic_object']:.2f} | {a['unfiltered_cell']:.2f} | "
                                 f"{a['no_cell_with_room']:.2f} |")
        lines.append("")
    return "\n".join(lines)


def porous_study(porous_parts: dict) -> dict:
    """Parts of ``bench_frozen_eval.py porous``, merged per failure-memory radius: the
    baselines as they are, the runs' agents grouped by what they trained on (mean and worst over
    the runs, whichever parts they were scored in), per cell, with the share of each policy's
    picks that failed on a porous top."""
    groups: dict[str, dict[str, list[dict]]] = {}
    commands: dict[str, list] = {}
    for part in porous_parts.values():
        radius = f"r={part.get('avoid_failed_radius', 0):g}"
        commands.setdefault(radius, []).append(part.get("command"))
        for pol, row in part["results"].items():
            label = pol.rsplit(", ", 1)[0] if pol.startswith("csar ") else pol
            groups.setdefault(radius, {}).setdefault(label, []).append(row)
    out = {}
    for radius, by_label in groups.items():
        rows = {}
        for label, rs in by_label.items():
            rows[label] = {c: {
                "mean": float(np.mean([r[c]["success"] for r in rs])),
                "min": float(np.min([r[c]["success"] for r in rs])), "n": len(rs),
                "porous_failures": float(np.mean([r[c].get("failures_porous", 0)
                                                  / r[c]["num_picks"] for r in rs]))}
                for c in rs[0]}
        out[radius] = {"rows": rows, "commands": commands[radius]}
    return out


def format_porous(study: dict) -> str:
    """The porous-object study as markdown: success mean (worst over runs) and, in brackets,
    the share of picks that failed on a porous top."""
    lines = []
    for radius, s in sorted(study.items()):
        cells = list(dict.fromkeys(c for row in s["rows"].values() for c in row))
        lines += [f"failure memory {radius}: success mean (worst) [picks failed on a porous "
                  "top]", "", "| policy | " + " | ".join(cells) + " |",
                  "|---" * (len(cells) + 1) + "|"]
        for label, row in s["rows"].items():
            vals = []
            for c in cells:
                v = row.get(c)
                vals.append("" if v is None else
                            f"{v['mean']:.2f}" + (f" ({v['min']:.2f})" if v["n"] > 1 else "")
                            + f" [{v['porous_failures']:.2f}]")
            lines.append(f"| {label}" + (f" ({next(iter(row.values()))['n']} runs)"
                                          if next(iter(row.values()))["n"] > 1 else "")
                         + " | " + " | ".join(vals) + " |")
        lines.append("")
    return "\n".join(lines)
