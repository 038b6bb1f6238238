"""Serialise the tracker's nets (:class:`~perception.tracking.fusion_net.FusionNet`,
:class:`~perception.tracking.box_net.BoxNet`) with their provenance.

Pure: this module turns a net + provenance into ``bytes`` and ``bytes`` back into a net; it never
touches the file system (the ``flightsvc`` side reads and writes files: ``flightsvc.lab.train``
``read_weights``/``write_weights`` and the tracker registry).

Format (:mod:`perception.netfile`, the one format of the project's small nets: ``.npz``, numpy's
zip of ``.npy`` members, loaded with ``allow_pickle=False`` so a file can never run code):

* ``param/<name>`` — one float32 array per ``state_dict`` entry (persistent buffers included);
* ``__meta__`` — a uint8 array holding UTF-8 JSON ``{"format": FORMAT | BOX_FORMAT,
  "net_config": {...}, "sha256": <digest of the parameters>, "provenance": {...}}``. The format tag
  names the net; :func:`loads_weights` refuses a file of the other kind.

The digest covers every parameter's name, shape and bytes, so a file that unzips but was edited
or mixed up fails loudly instead of tracking with wrong weights. Round trips are bit-exact.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Generic, TypeVar, overload

from perception.netfile import NetFileError, dump_net, load_net
from perception.tracking.box_net import BoxNet, BoxNetConfig
from perception.tracking.fusion_net import FusionNet, NetConfig

__all__ = ["BOX_FORMAT", "FORMAT", "LoadedWeights", "WeightsError", "dumps_weights", "loads_weights"]

FORMAT = "flightsvc-fusionnet/1"
BOX_FORMAT = "flightsvc-boxnet/1"
Net = TypeVar("Net", FusionNet, BoxNet)


class WeightsError(NetFileError):
    """The bytes are not a valid FusionNet weights file (truncated, corrupt, wrong format)."""


@dataclass(frozen=True, slots=True, eq=False)
class LoadedWeights(Generic[Net]):
    """A net in eval mode and the provenance dict stored with it."""

    net: Net
    provenance: dict[str, Any]


def dumps_weights(net: FusionNet | BoxNet, provenance: Mapping[str, Any]) -> bytes:
    """The weights file for ``net`` as bytes; ``provenance`` must be JSON-serialisable."""
    return dump_net(net, BOX_FORMAT if isinstance(net, BoxNet) else FORMAT, net.config, provenance)


@overload
def loads_weights(data: bytes) -> LoadedWeights[FusionNet]: ...
@overload
def loads_weights(data: bytes, kind: type[Net]) -> LoadedWeights[Net]: ...


def loads_weights(data: bytes, kind: type[Any] = FusionNet) -> LoadedWeights[Any]:
    """Parse a weights file's bytes → :class:`LoadedWeights` holding a ``kind`` net (default
    :class:`FusionNet`); :class:`WeightsError` if invalid or a file for another net."""
    def build(cfg: dict[str, Any]) -> FusionNet | BoxNet:
        return BoxNet(BoxNetConfig(**cfg)) if kind is BoxNet else FusionNet(NetConfig(**cfg))

    try:
        net, prov = load_net(data, BOX_FORMAT if kind is BoxNet else FORMAT, build)
    except NetFileError as exc:
        raise WeightsError(str(exc)) from exc
    return LoadedWeights(net, prov)
