"""Diagnostics of learned and baseline policies on held-out scenes.

    python recipes/diagnose.py diagnostic=start                     # the reference's start
    python recipes/diagnose.py diagnostic=start 'csar_overrides=["pretrain.level=0.7"]'
    python recipes/diagnose.py diagnostic=bottleneck                # heuristic, stride-2/4 Q-map
    python recipes/diagnose.py diagnostic=kinds 'runs=[runs/bench_frozen_eval/seed0-default]' \
        with_start=true object_sets=[novel] num_scenes=12          # best pixel, per object kind
    python recipes/diagnose.py diagnostic=failures 'runs=[RUN]'     # why the real agent fails
    python recipes/diagnose.py diagnostic=reset                     # the real cell's bin reset
    python recipes/diagnose.py preset=smoke                         # < 1 min

The cells are those of the csar config ``csar_preset`` + ``csar_overrides`` (default: the
studies' reference, ``preset=reference``), or of the runs' own ``config.yaml``. Writes
``<out_dir>/<diagnostic>.json`` (the config, the results, the machine). See
csar_torchrl/experiments/diagnostics.py and docs/evaluation.md.
"""

from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from csar_torchrl.experiments import diagnostics, write_json
from csar_torchrl.experiments.frozen_eval import format_table
from csar_torchrl.experiments.recipe_config import compose_recipe_config
from csar_torchrl.experiments.studies import machine_info

CSAR_CONFIG = Path(__file__).resolve().parent / "config" / "csar"


@hydra.main(config_path="config/diagnose", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    torch.set_num_threads(int(cfg.num_threads))
    csar = compose_recipe_config(CSAR_CONFIG, [f"preset={cfg.csar_preset}", *cfg.csar_overrides])
    cells = dict(robots=list(cfg.cells), object_sets=list(cfg.object_sets),
                 num_scenes=int(cfg.num_scenes), picks_per_scene=int(cfg.picks_per_scene),
                 progress=print)
    runs = list(cfg.runs)
    if cfg.diagnostic == "start":
        res = diagnostics.evaluate_start(csar, **cells)
        print(format_table(res["results"]))
    elif cfg.diagnostic == "bottleneck":
        res = diagnostics.heuristic_through_stride(csar, strides=list(cfg.strides), **cells)
        print(format_table(res))
    elif cfg.diagnostic == "kinds":
        run_cfg = OmegaConf.load(Path(runs[0]) / "config.yaml") if runs else csar
        policies = diagnostics.kinds_policies(csar, runs, robots_of_run=list(cfg.robots_of_run),
                                              with_start=bool(cfg.with_start))
        res = diagnostics.best_pixel_by_kind(policies, run_cfg, robots=list(cfg.cells),
                                             object_set=str(cfg.object_sets[0]),
                                             num_scenes=int(cfg.num_scenes))
        for name, by_cell in res.items():
            for cell, by_kind in by_cell.items():
                print(f"{name:<48} {cell:<12} " + "  ".join(
                    f"{kind} {v['sealable']}/{v['objects']}" for kind, v in by_kind.items()))
    elif cfg.diagnostic == "failures":
        if not runs:
            raise ValueError("diagnostic=failures needs runs=[RUN, ...] (finished run folders).")
        cells.pop("robots")
        res = {str(r): diagnostics.failure_diagnosis(r, **cells) for r in runs}
        for run, table in res.items():
            for name, row in table.items():
                for cell, s in row.items():
                    print(run, name, cell, {k: s[k] for k in diagnostics.FAILURE_KEYS})
    elif cfg.diagnostic == "reset":
        res = diagnostics.reset_failures(object_sets=list(cfg.object_sets))
        for oset, c in res.items():
            print(f"{oset}: {c['failures']} of {c['bin_picks']} bin picks failed")
    else:
        raise ValueError(f"diagnostic={cfg.diagnostic!r}: choose one of "
                         f"{list(diagnostics.DIAGNOSTICS)}.")
    out = Path(cfg.out_dir)
    path = write_json(out / f"{cfg.diagnostic}.json", {
        "config": OmegaConf.to_container(cfg, resolve=True), "results": res,
        "machine": machine_info()})
    print(f"results: {path}")


if __name__ == "__main__":
    main()
