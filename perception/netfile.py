"""One file format for every small net the project ships: parameters + config + provenance.

Pure (bytes in, bytes out; the ``flightsvc`` side does the file I/O). ``.npz`` loaded with
``allow_pickle=False`` (a file can never run code): ``param/<name>`` one float32 array per
``state_dict`` entry, ``__meta__`` UTF-8 JSON ``{"format", "net_config", "sha256", "provenance"}``.
The digest covers every parameter's name, shape and bytes, so an edited or mixed-up file fails
loudly. The format tag names the net; a file of another net is refused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import zipfile
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt
import torch

__all__ = ["NetFileError", "dump_net", "load_net"]

M = TypeVar("M", bound=torch.nn.Module)
_META = "__meta__"
_PREFIX = "param/"


class NetFileError(ValueError):
    """The bytes are not a valid weights file of the expected net (truncated, corrupt, other net)."""


def _digest(arrays: Mapping[str, npt.NDArray[np.float32]]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def dump_net(net: torch.nn.Module, fmt: str, config: Any, provenance: Mapping[str, Any]) -> bytes:
    """The weights file of ``net`` (``config``: its dataclass config) as bytes."""
    arrays = {k: v.detach().cpu().to(torch.float32).numpy().copy() for k, v in net.state_dict().items()}
    meta = {"format": fmt, "net_config": dataclasses.asdict(config), "sha256": _digest(arrays),
            "provenance": dict(provenance)}
    try:
        meta_bytes = json.dumps(meta, sort_keys=True).encode()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"provenance is not JSON-serialisable: {exc}") from exc
    members: dict[str, npt.NDArray[Any]] = {_PREFIX + k: v for k, v in arrays.items()}
    members[_META] = np.frombuffer(meta_bytes, dtype=np.uint8)
    buf = io.BytesIO()
    np.savez_compressed(buf, **members)  # type: ignore[arg-type]
    return buf.getvalue()


def load_net(data: bytes, fmt: str, build: Callable[[dict[str, Any]], M]) -> tuple[M, dict[str, Any]]:
    """``(net in eval mode, provenance)`` from a weights file of format ``fmt``; ``build`` makes the
    net from the stored config (lists already turned into tuples)."""
    if not data:
        raise NetFileError("empty weights data")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            members = {name: np.asarray(npz[name]) for name in npz.files}
        meta = json.loads(members.pop(_META).tobytes().decode())
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError, UnicodeDecodeError) as exc:
        raise NetFileError(f"not a readable weights file (truncated or corrupt?): {exc}") from exc
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        found = meta.get("format") if isinstance(meta, dict) else meta
        raise NetFileError(f"unsupported weights format {found!r} (expected {fmt!r})")
    arrays = {k[len(_PREFIX):]: v.astype(np.float32, copy=False)
              for k, v in members.items() if k.startswith(_PREFIX)}
    if _digest(arrays) != meta.get("sha256"):
        raise NetFileError("weights checksum mismatch (file corrupt or edited)")
    try:
        raw = meta["net_config"]
        net = build({k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()})
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise NetFileError(f"bad net_config in weights file: {exc}") from exc
    expected = net.state_dict()
    if set(expected) != set(arrays) or any(tuple(v.shape) != arrays[k].shape for k, v in expected.items()):
        raise NetFileError("parameter names or shapes differ from the net_config's net")
    net.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in arrays.items()})
    prov = meta.get("provenance", {})
    return net.eval(), dict(prov) if isinstance(prov, dict) else {}
