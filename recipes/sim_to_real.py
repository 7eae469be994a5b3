"""Sim-to-real: fine-tune the pre-trained model on the real robot alone, no consensus
(paper Fig. 4), compared with Sim-and-Real (CSAR) and the shared-replay baseline.

    python recipes/sim_to_real.py                             # sim_to_real vs sim_and_real, 3 seeds
    python recipes/sim_to_real.py strategies=[sim_to_real] seeds=[0]    # one sim-to-real run
    python recipes/sim_to_real.py strategies=[sim_to_real,sim_and_real,shared_replay]
    python recipes/sim_to_real.py preset=smoke                # < 1 min

Every strategy starts from the same cached pre-trained model (``pretrain.level``); results:
<out_dir>/csar_sim_to_real.{json,csv,png}.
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
LABELS = {"sim_to_real": "sim-to-real (real alone)", "sim_and_real": "sim-and-real (CSAR)",
          "shared_replay": "shared replay (1 agent)"}


@hydra.main(config_path="config/sim_to_real", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    validate_recipe_config("sim_to_real", cfg)
    variants = {LABELS.get(s, s): [f"strategy={s}"] for s in cfg.strategies}
    validate_study_variants(CSAR_CONFIG, variants, seeds=cfg.seeds, preset=cfg.csar_preset,
                            overrides=cfg.csar_overrides)  # every run's config, before any work
    results = run_study("csar_sim_to_real", variants, config_dir=CSAR_CONFIG, seeds=cfg.seeds,
                        out_dir=cfg.out_dir, preset=cfg.csar_preset,
                        overrides=cfg.csar_overrides, title="Sim-and-real vs sim-to-real")
    print(format_study(results))


if __name__ == "__main__":
    main()
