"""Ablation: consensus graph (complete, star, ring, line) and order (CTA vs ATC).

    python recipes/ablate_topology.py                         # 4 graphs x 2 orders x 3 seeds
    python recipes/ablate_topology.py topologies=[star,ring] orders=[cta]
    python recipes/ablate_topology.py preset=smoke            # < 1 min

``star``: the real robot at the centre, connected with every sim robot (the paper's figure).
Metropolis weights on every graph; results: <out_dir>/csar_topology.{json,csv,png}.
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


@hydra.main(config_path="config/ablate_topology", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    validate_recipe_config("ablate_topology", cfg)
    variants = {f"{t} {o.upper()}": [f"consensus.topology={t}", f"consensus.order={o}"]
                for t in cfg.topologies for o in cfg.orders}
    validate_study_variants(CSAR_CONFIG, variants, seeds=cfg.seeds, preset=cfg.csar_preset,
                            overrides=cfg.csar_overrides)  # every run's config, before any work
    results = run_study("csar_topology", variants, config_dir=CSAR_CONFIG, seeds=cfg.seeds,
                        out_dir=cfg.out_dir, preset=cfg.csar_preset,
                        overrides=cfg.csar_overrides, title="CSAR: topology and order")
    print(format_study(results))


if __name__ == "__main__":
    main()
