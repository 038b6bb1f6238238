"""The canonical event dtype, event packets and time slicing.

One structured dtype everywhere: ``t`` int64 µs, ``x``/``y`` uint16, ``p`` int8 (±1), sorted by
``t`` within a packet. Functions here never write to their inputs.
"""

from perception.events._frames import count_frame, polarity_frame
from perception.events._packet import (
    EVENT_DTYPE,
    EventPacket,
    concat_packets,
    make_events,
    slice_by_time,
    split_at,
)
from perception.events._voxel import DEFAULT_NUM_BINS, patch_affine, voxel_grid, voxel_patch

__all__ = [
    "DEFAULT_NUM_BINS",
    "EVENT_DTYPE",
    "EventPacket",
    "concat_packets",
    "count_frame",
    "make_events",
    "patch_affine",
    "polarity_frame",
    "slice_by_time",
    "split_at",
    "voxel_grid",
    "voxel_patch",
]
