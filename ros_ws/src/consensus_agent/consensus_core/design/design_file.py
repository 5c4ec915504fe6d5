"""A precomputed design stored in a file: what a node process loads instead of designing the network.

The launcher designs the network once per run (it has to, to validate it) and writes it next to the
effective configuration (``<run_dir>/design.bin``, :func:`write_design`); every agent process given
``-p design:=<file>`` loads it (:func:`load_design`) instead of re-deriving the linearisation, the
compensators and the gain from the configuration. The configuration file stays the source of truth:
the design file records the SHA-256 of that file's bytes and of this library's code, and a file made
from another configuration, or by another version of the library, is refused
(:class:`~consensus_core.errors.DesignFileError`), never used.

Format: one line ``CONSENSUS-DESIGN <version>``, one line of JSON (the header: format, code and
config hashes, the experiment and agent names), then the pickled
:class:`~consensus_core.design.network_design.NetworkDesign` without sympy objects (format 2): each
expression, symbol and matrix is stored as its text (:class:`~consensus_core.models.frozen.FrozenExpr`),
and each numeric function the nodes call as the Python source ``sympy.lambdify`` printed for it
(:class:`~consensus_core.models.frozen.GeneratedCode`, executed with numpy alone when loaded). Before
storing, the launcher builds every agent's stepper once
(:func:`~consensus_core.simulation.agent_step.prepare_for_nodes`; the stepper belongs to the simulation
layer, above this one), so that what a node calls exists: beta_i (the per-sample check), the xi map, and
either the compiled step (built into the compiled-code cache, where the nodes find it by its design key)
or, for the numpy step (``CONSENSUS_STEP=numpy``, or no compiler), the lambdified parts(x), xi(x), h(x).
Loading a design therefore imports neither sympy nor scipy, and gives the same numbers as the design
computed from the file, bit for bit (pickle keeps every float, and the numeric functions are the same code
over the same numpy functions). Something symbolic asked of a loaded design after all (generating the C
step on a cache miss) thaws the text back into sympy (:func:`~consensus_core.models.frozen.thaw_all`).

Trust: loading a pickle runs code named in it; load only design files from run directories you
trust (the launcher writes the file, its own nodes read it).
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
from pathlib import Path

from ..errors import DesignFileError
from ..models.frozen import FreezingPickler
from .network_design import NetworkDesign

__all__ = ["DESIGN_FILE_NAME", "FORMAT_VERSION", "code_version", "config_digest", "write_design", "load_design",
           "read_header"]

#: the name of the design file in a run directory (next to ``config.yaml``)
DESIGN_FILE_NAME = "design.bin"
FORMAT_VERSION = 2
_MAGIC = b"CONSENSUS-DESIGN"
_CODE_VERSION: str | None = None


def code_version() -> str:
    """SHA-256 (24 hex digits) of every ``.py`` file of ``consensus_core`` (path and bytes): any change
    of the library makes stored designs stale."""
    global _CODE_VERSION
    if _CODE_VERSION is None:
        root = Path(__file__).resolve().parents[1]
        h = hashlib.sha256()
        for p in sorted(root.rglob("*.py")):
            h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
        _CODE_VERSION = h.hexdigest()[:24]
    return _CODE_VERSION


def config_digest(config_file: str | Path) -> str:
    """SHA-256 of the configuration file's bytes.

    Raises
    ------
    DesignFileError
        The file cannot be read.
    """
    try:
        return hashlib.sha256(Path(config_file).read_bytes()).hexdigest()
    except OSError as exc:
        raise DesignFileError(f"cannot read the configuration file the design is checked against: "
                              f"{exc.strerror or exc}", source=str(config_file)) from None


def write_design(design: NetworkDesign, path: str | Path, *, config_file: str | Path) -> Path:
    """Store ``design`` (computed from ``config_file``) at ``path``, without sympy objects; written to a
    temporary file and renamed, so a reader never sees half a file. Returns the absolute path.

    The numeric functions stored are those generated so far: a design written for the nodes has been
    through :func:`~consensus_core.simulation.agent_step.prepare_for_nodes` first (else a node loading
    it derives them again, with sympy).
    """
    path = Path(path)
    header = {"format": FORMAT_VERSION, "code": code_version(), "config_sha256": config_digest(config_file),
              "config": str(config_file), "experiment": design.config.name,
              "agents": [a.name for a in design.agents]}
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(_MAGIC + b" " + str(FORMAT_VERSION).encode() + b"\n")
        fh.write(json.dumps(header).encode() + b"\n")
        FreezingPickler(fh, protocol=pickle.HIGHEST_PROTOCOL).dump(design)   # sympy objects as text
    os.replace(tmp, path)
    return path.resolve()


def read_header(path: str | Path) -> tuple[dict, int]:
    """The header of a design file and the offset of its payload.

    Raises
    ------
    DesignFileError
        Unreadable, not a design file, or another format version.
    """
    src = str(path)
    try:
        with open(path, "rb") as fh:
            magic = fh.readline(64)
            line = fh.readline(1 << 20)
            offset = fh.tell()
    except OSError as exc:
        raise DesignFileError(f"cannot read: {exc.strerror or exc}", source=src) from None
    if not magic.startswith(_MAGIC + b" "):
        raise DesignFileError(f"not a design file (expected a first line {_MAGIC.decode()} <version>)", source=src)
    if magic.strip() != _MAGIC + b" " + str(FORMAT_VERSION).encode():
        raise DesignFileError(f"design file format {magic.strip().decode(errors='replace')!r}, this library reads "
                              f"format {FORMAT_VERSION}; remove the file (the launcher writes a new one per run)",
                              source=src)
    try:
        header = json.loads(line)
        if not isinstance(header, dict):
            raise ValueError("not an object")
    except ValueError as exc:
        raise DesignFileError(f"damaged header ({exc})", source=src) from None
    return header, offset


def load_design(path: str | Path, *, config_file: str | Path) -> NetworkDesign:
    """The design stored at ``path``, checked to be made from ``config_file`` (its bytes) by this code.

    Raises
    ------
    DesignFileError
        Unreadable or damaged file, another format, or stale: another configuration file (content) or
        another version of the library (the message says which, and that the config path is the fallback).
    """
    src = str(path)
    header, offset = read_header(path)
    if header.get("code") != code_version():
        raise DesignFileError(f"stale design: written by another version of consensus_core (code {header.get('code')}, "
                              f"this is {code_version()}); leave out the design parameter (the node then designs "
                              f"from its config) or launch again", source=src, key="code")
    digest = config_digest(config_file)
    if header.get("config_sha256") != digest:
        raise DesignFileError(f"stale design: made from a configuration other than {str(config_file)!r} (SHA-256 "
                              f"{str(header.get('config_sha256'))[:12]}..., the file now has {digest[:12]}...); "
                              f"leave out the design parameter or launch again", source=src, key="config_sha256")
    try:
        with open(path, "rb") as fh:
            fh.seek(offset)
            design = pickle.load(fh)
    except OSError as exc:
        raise DesignFileError(f"cannot read: {exc.strerror or exc}", source=src) from None
    except Exception as exc:  # noqa: BLE001 - a truncated or damaged pickle raises many kinds
        raise DesignFileError(f"damaged design payload ({type(exc).__name__}: {exc})", source=src) from None
    if not isinstance(design, NetworkDesign):
        raise DesignFileError(f"expected a NetworkDesign, found {type(design).__name__}", source=src)
    return design
