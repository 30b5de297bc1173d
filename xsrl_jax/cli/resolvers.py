"""The OmegaConf resolvers the Hydra configs use (``conf_transfer/rae.yaml``: ``rae_name``,
``conf_transfer/config.yaml``: ``basename``), registered once per process by the commands that compose them."""

from __future__ import annotations

import os

from omegaconf import OmegaConf

__all__ = ["register_rae", "register_transfer"]


def register_rae() -> None:
    if not OmegaConf.has_resolver("rae_name"):
        OmegaConf.register_new_resolver("rae_name", lambda explor: "rae_explor" if explor else "rae")


def register_transfer() -> None:
    if not OmegaConf.has_resolver("basename"):
        OmegaConf.register_new_resolver("basename", lambda p: os.path.basename(os.path.normpath(str(p))) if p else "")
