"""Serialise the tracker's nets (:class:`~perception.tracking.fusion_net.FusionNet`,
:class:`~perception.tracking.box_net.BoxNet`) with their provenance.

Pure: this module turns a net + provenance into ``bytes`` and ``bytes`` back into a net; it never
touches the file system (the ``flightsvc`` side reads and writes files: ``flightsvc.lab.train``
``read_weights``/``write_weights`` and the tracker registry).

Format (``.npz``, numpy's zip of ``.npy`` members, loaded with ``allow_pickle=False`` so a file
can never run code):

* ``param/<name>`` — one float32 array per ``state_dict`` entry (persistent buffers included);
* ``__meta__`` — a uint8 array holding UTF-8 JSON ``{"format": FORMAT | BOX_FORMAT,
  "net_config": {...}, "sha256": <digest of the parameters>, "provenance": {...}}``. The format tag
  names the net; :func:`loads_weights` refuses a file of the other kind.

The digest covers every parameter's name, shape and bytes, so a file that unzips but was edited
or mixed up fails loudly instead of tracking with wrong weights. Round trips are bit-exact.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Generic, TypeVar, overload

import numpy as np
import numpy.typing as npt
import torch

from perception.tracking.box_net import BoxNet, BoxNetConfig
from perception.tracking.fusion_net import FusionNet, NetConfig

__all__ = ["BOX_FORMAT", "FORMAT", "LoadedWeights", "WeightsError", "dumps_weights", "loads_weights"]

FORMAT = "flightsvc-fusionnet/1"
BOX_FORMAT = "flightsvc-boxnet/1"
Net = TypeVar("Net", FusionNet, BoxNet)
_META = "__meta__"
_PREFIX = "param/"


class WeightsError(ValueError):
    """The bytes are not a valid FusionNet weights file (truncated, corrupt, wrong format)."""


@dataclass(frozen=True, slots=True, eq=False)
class LoadedWeights(Generic[Net]):
    """A net in eval mode and the provenance dict stored with it."""

    net: Net
    provenance: dict[str, Any]


def _digest(arrays: Mapping[str, npt.NDArray[np.float32]]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _state_arrays(net: torch.nn.Module) -> dict[str, npt.NDArray[np.float32]]:
    return {k: v.detach().cpu().to(torch.float32).numpy().copy() for k, v in net.state_dict().items()}


def dumps_weights(net: FusionNet | BoxNet, provenance: Mapping[str, Any]) -> bytes:
    """The weights file for ``net`` as bytes; ``provenance`` must be JSON-serialisable."""
    arrays = _state_arrays(net)
    meta = {
        "format": BOX_FORMAT if isinstance(net, BoxNet) else FORMAT,
        "net_config": dataclasses.asdict(net.config),  # tuples become JSON lists
        "sha256": _digest(arrays),
        "provenance": dict(provenance),
    }
    try:
        meta_bytes = json.dumps(meta, sort_keys=True).encode()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"provenance is not JSON-serialisable: {exc}") from exc
    buf = io.BytesIO()
    members: dict[str, npt.NDArray[Any]] = {_PREFIX + k: v for k, v in arrays.items()}
    members[_META] = np.frombuffer(meta_bytes, dtype=np.uint8)
    np.savez_compressed(buf, **members)  # type: ignore[arg-type]
    return buf.getvalue()


@overload
def loads_weights(data: bytes) -> LoadedWeights[FusionNet]: ...
@overload
def loads_weights(data: bytes, kind: type[Net]) -> LoadedWeights[Net]: ...


def loads_weights(data: bytes, kind: type[Any] = FusionNet) -> LoadedWeights[Any]:
    """Parse a weights file's bytes → :class:`LoadedWeights` holding a ``kind`` net (default
    :class:`FusionNet`); :class:`WeightsError` if invalid or a file for another net."""
    if not data:
        raise WeightsError("empty weights data")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            members = {name: np.asarray(npz[name]) for name in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise WeightsError(f"not a readable weights file (truncated or corrupt?): {exc}") from exc
    if _META not in members:
        raise WeightsError("weights file has no metadata member")
    try:
        meta = json.loads(members.pop(_META).tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise WeightsError(f"weights metadata is not valid JSON: {exc}") from exc
    expected_format = BOX_FORMAT if kind is BoxNet else FORMAT
    if not isinstance(meta, dict) or meta.get("format") != expected_format:
        found = meta.get("format") if isinstance(meta, dict) else meta
        raise WeightsError(f"unsupported weights format {found!r} (expected {expected_format!r})")
    arrays = {k[len(_PREFIX):]: v.astype(np.float32, copy=False) for k, v in members.items()
              if k.startswith(_PREFIX)}
    if _digest(arrays) != meta.get("sha256"):
        raise WeightsError("weights checksum mismatch (file corrupt or edited)")
    net: FusionNet | BoxNet
    try:
        raw = meta["net_config"]
        if kind is BoxNet:
            fields: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()}
            net = BoxNet(BoxNetConfig(**fields))
        else:
            net = FusionNet(NetConfig(**raw))
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise WeightsError(f"bad net_config in weights file: {exc}") from exc
    expected = net.state_dict()
    if set(expected) != set(arrays):
        raise WeightsError(f"parameter names differ: missing {sorted(set(expected) - set(arrays))}, "
                           f"unexpected {sorted(set(arrays) - set(expected))}")
    for name, ref in expected.items():
        if tuple(ref.shape) != arrays[name].shape:
            raise WeightsError(f"parameter {name}: shape {arrays[name].shape}, expected {tuple(ref.shape)}")
    net.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in arrays.items()})
    prov = meta.get("provenance", {})
    return LoadedWeights(net.eval(), dict(prov) if isinstance(prov, dict) else {})
