"""Ablation: number of simulated agents (paper Fig. 5: 1, 2, 3 sim + 1 real; beyond it: 5, 7).

    python recipes/ablate_num_sim.py                          # 1/2/3/5/7 sim x 3 seeds
    python recipes/ablate_num_sim.py num_sims=[1,2,3] seeds=[0,1,2,3]
    python recipes/ablate_num_sim.py preset=smoke             # < 1 min

Each variant x seed is one csar run (recipes/config/csar, preset ``csar_preset``, plus
``csar_overrides``); results: <out_dir>/csar_num_sim.{json,csv,png}.
"""

from pathlib import Path

import hydra
from omegaconf import DictConfig

from csar_torchrl.experiments.config_validation import (
    validate_recipe_config,
    validate_study_variants,
)
from csar_torchrl.experiments.studies import format_study, run_study

CSAR_CONFIG = Path(__file__).resolve().parent / "config" / "csar"


@hydra.main(config_path="config/ablate_num_sim", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    validate_recipe_config("ablate_num_sim", cfg)
    variants = {f"{n} sim + 1 real": [f"num_sim={n}"] for n in cfg.num_sims}
    validate_study_variants(CSAR_CONFIG, variants, seeds=cfg.seeds, preset=cfg.csar_preset,
                            overrides=cfg.csar_overrides)  # every run's config, before any work
    results = run_study("csar_num_sim", variants, config_dir=CSAR_CONFIG, seeds=cfg.seeds,
                        out_dir=cfg.out_dir, preset=cfg.csar_preset,
                        overrides=cfg.csar_overrides, title="CSAR: number of sim agents")
    print(format_study(results))


if __name__ == "__main__":
    main()
