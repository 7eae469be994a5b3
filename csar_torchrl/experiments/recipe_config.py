"""A recipe's config as the recipe run gets it, composed by hydra's own compose API.

Other recipes, diagnostics, benchmarks and tests build a ``csar`` config (its ``config.yaml``,
the preset its defaults list names, the presets that preset includes, the overrides) without
running the recipe: :func:`compose_recipe_config` calls ``hydra.initialize_config_dir`` and
``hydra.compose`` on the recipe's config folder, so the config is the one
``python recipes/csar.py <overrides>`` trains on (hydra's defaults lists, ``+key=`` / ``~key``
overrides and its errors included). It also works from inside another recipe's
``@hydra.main``: the running app's hydra is set aside while composing and put back after.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from omegaconf import DictConfig

__all__ = ["compose_recipe_config"]


def compose_recipe_config(
    config_dir: str | os.PathLike, overrides: Sequence[str] = (), *, config_name: str = "config",
) -> DictConfig:
    """The config a recipe whose config folder is ``config_dir`` runs with under ``overrides``.

    Args:
        config_dir: the recipe's config folder (e.g. ``recipes/config/csar``: ``config.yaml``
            and its groups such as ``preset/``).
        overrides: hydra overrides as on the command line, e.g. ``["preset=lite_paper",
            "seed=3", "+env.real.porous_fraction=0.2"]``.
        config_name: the primary config's name in ``config_dir``.

    Returns:
        The composed config, unresolved and in struct mode as the recipe's ``main`` receives it
        (no ``hydra`` node).

    Raises:
        hydra.errors.HydraException: an override hydra rejects (an unknown key without ``+``,
            a preset that does not exist, ...).

    Examples:
        >>> from pathlib import Path
        >>> import csar_torchrl
        >>> conf = Path(csar_torchrl.__file__).parents[1] / "recipes" / "config" / "csar"
        >>> cfg = compose_recipe_config(conf, ["preset=smoke", "num_sim=1"])
        >>> cfg.num_sim, cfg.net.heightmap_size, "hydra" in cfg
        (1, 32, False)
    """
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    outer = GlobalHydra.instance()
    running = outer.hydra if outer.is_initialized() else None  # inside another @hydra.main
    outer.clear()
    try:
        with initialize_config_dir(config_dir=str(Path(config_dir).resolve()),
                                   version_base=None):
            return compose(config_name, overrides=list(overrides))
    finally:
        if running is not None:
            GlobalHydra.instance().clear()
            GlobalHydra.instance().initialize(running)
