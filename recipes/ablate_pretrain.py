"""Ablation: sim pre-training level before CSAR (paper Fig. 6: 0.3, 0.5, 0.7, 0.9; 0.5 best).

    python recipes/ablate_pretrain.py                         # 4 levels x 3 seeds
    python recipes/ablate_pretrain.py levels=[0.5,0.9] seeds=[0]
    python recipes/ablate_pretrain.py preset=smoke            # < 1 min

The pre-trained models come from one cached sim-only pre-training (``pretrain.cache_dir``),
saved the first step the windowed sim success reaches each level; results:
<out_dir>/csar_pretrain.{json,csv,png}.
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


@hydra.main(config_path="config/ablate_pretrain", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    validate_recipe_config("ablate_pretrain", cfg)
    levels = [float(lv) for lv in cfg.levels]
    variants = {f"pre-trained to {lv:g}": [f"pretrain.level={lv}"] for lv in levels}
    validate_study_variants(CSAR_CONFIG, variants, seeds=cfg.seeds, preset=cfg.csar_preset,
                            overrides=cfg.csar_overrides)  # every run's config, before any work
    results = run_study("csar_pretrain", variants, config_dir=CSAR_CONFIG, seeds=cfg.seeds,
                        out_dir=cfg.out_dir, preset=cfg.csar_preset,
                        overrides=cfg.csar_overrides, title="CSAR: sim pre-training level")
    print(format_study(results))


if __name__ == "__main__":
    main()
