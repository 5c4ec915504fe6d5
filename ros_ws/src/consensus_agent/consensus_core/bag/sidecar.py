"""``experiment.yaml``: the experiment's config and design, stored beside the bag's own files.

The same text also travels in the bag (``<ns>/experiment``, ``consensus_interfaces/msg/Experiment``);
the sidecar makes a recording's provenance readable with a text editor and survives even when that
message was never recorded. It lives inside the bag directory: rosbags and ``ros2 bag`` read only
``metadata.yaml`` and the files it lists (``relative_file_paths``), so an extra file is ignored.

Format (YAML mapping)::

    format: consensus_experiment/1
    name: <experiment name or null>
    config_yaml: |
      <the experiment configuration, verbatim>
    design_yaml: |
      <the computed design, verbatim>
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import yaml

from ..errors import BagError

__all__ = ["SIDECAR_NAME", "SIDECAR_FORMAT", "Sidecar", "write_sidecar", "read_sidecar"]

SIDECAR_NAME = "experiment.yaml"
SIDECAR_FORMAT = "consensus_experiment/1"


class Sidecar(NamedTuple):
    """Contents of ``experiment.yaml``; the YAML texts are kept verbatim."""

    name: str | None
    config_yaml: str
    design_yaml: str


class _LiteralDumper(yaml.SafeDumper):
    """SafeDumper that writes multi-line strings as literal blocks (a private subclass: no global change)."""


def _str_representer(dumper: yaml.SafeDumper, value: str) -> yaml.ScalarNode:
    style = "|" if "\n" in value else None
    return dumper.represent_scalar("tag:yaml.org,2002:str", value, style=style)


_LiteralDumper.add_representer(str, _str_representer)


def write_sidecar(
    bag_dir: str | Path, config_yaml: str, design_yaml: str, *, name: str | None = None
) -> Path:
    """Write ``<bag_dir>/experiment.yaml`` atomically (temporary file, then rename).

    Parameters
    ----------
    bag_dir
        The bag directory; it must exist (a rosbags ``Writer`` creates it when opened).
    config_yaml, design_yaml
        The experiment configuration and computed design, as YAML text; stored verbatim.
    name
        Experiment name (optional).

    Returns
    -------
    Path of the written file.
    """
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise BagError(f"{bag_dir}: expected an existing bag directory for {SIDECAR_NAME}")
    for label, value in (("config_yaml", config_yaml), ("design_yaml", design_yaml)):
        if not isinstance(value, str):
            raise BagError(f"{bag_dir}: {label}: expected str, found {type(value).__name__}")
    doc = {"format": SIDECAR_FORMAT, "name": name, "config_yaml": config_yaml, "design_yaml": design_yaml}
    text = yaml.dump(doc, Dumper=_LiteralDumper, sort_keys=False, allow_unicode=True)
    path = bag_dir / SIDECAR_NAME
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path


def read_sidecar(bag_dir: str | Path) -> Sidecar | None:
    """Read ``<bag_dir>/experiment.yaml``; None when the bag has none.

    Raises
    ------
    BagError
        The file exists but is not a sidecar of this format.
    """
    path = Path(bag_dir) / SIDECAR_NAME
    if not path.is_file():
        return None
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise BagError(f"{path}: cannot read experiment sidecar: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != SIDECAR_FORMAT:
        found = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise BagError(f"{path}: expected format {SIDECAR_FORMAT!r}, found {found!r}")
    for key in ("config_yaml", "design_yaml"):
        if not isinstance(doc.get(key), str):
            raise BagError(f"{path}: key {key!r}: expected a string, found {type(doc.get(key)).__name__}")
    name = doc.get("name")
    return Sidecar(name=None if name is None else str(name), config_yaml=doc["config_yaml"], design_yaml=doc["design_yaml"])
