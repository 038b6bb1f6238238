"""The reference crop warped onto the objective crop by the key points, and the key-point map.

A similarity transform (``cv2.estimateAffinePartial2D``, RANSAC) from three or more point pairs;
one or two pairs give their median shift; none, the identity. The warp replicates the border and
also returns where the warped reference is real (not border).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from perception.enhance.keypoints import KeyPoints

__all__ = ["Aligned", "align_reference", "keypoint_map"]

F32 = npt.NDArray[np.float32]


@dataclass(frozen=True, slots=True, eq=False)
class Aligned:
    """``image``: the reference in objective coordinates; ``valid``: 1 where it came from inside the
    reference crop; ``matrix``: the 2x3 map reference → objective; ``inliers``: pairs that agree."""

    image: F32
    valid: F32
    matrix: npt.NDArray[np.float64]
    inliers: int


def align_reference(reference: F32, kp: KeyPoints, *, ransac_px: float = 2.0) -> Aligned:
    """``reference`` (HxW) warped onto the objective crop of the same size by ``kp``."""
    h, w = reference.shape
    m = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    inliers = 0
    if len(kp) >= 3:
        est, mask = cv2.estimateAffinePartial2D(kp.ref, kp.obj, method=cv2.RANSAC,
                                                ransacReprojThreshold=ransac_px, maxIters=200,
                                                confidence=0.98)
        if est is not None and np.all(np.isfinite(est)):
            m, inliers = est.astype(np.float64), int(mask.sum())
    if inliers == 0 and len(kp) >= 1:
        m[:, 2] = np.median(kp.obj - kp.ref, axis=0)
        inliers = len(kp)
    image = cv2.warpAffine(reference, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    valid = cv2.warpAffine(np.ones((h, w), np.float32), m, (w, h), flags=cv2.INTER_NEAREST,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return Aligned(image.astype(np.float32), valid.astype(np.float32), m, inliers)


def keypoint_map(kp: KeyPoints, shape: tuple[int, int], *, sigma: float = 1.5) -> F32:
    """A map of ``shape`` (h, w) with a unit Gaussian bump at each objective key point inside it
    (max 1; points outside are left out)."""
    h, w = shape
    out = np.zeros((h, w), np.float32)
    xi = np.rint(kp.obj[:, 0]).astype(np.intp)
    yi = np.rint(kp.obj[:, 1]).astype(np.intp)
    inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
    if inside.any():
        out[yi[inside], xi[inside]] = 1.0
        out = np.asarray(cv2.GaussianBlur(out, (0, 0), sigma), np.float32)
        out *= np.float32(1.0 / max(float(out.max()), 1e-6))
    return out
