"""Ball detection in one camera's frame (section IV-A).

As the paper describes: HSV colour thresholds give a mask, the background is subtracted,
and size and shape features pick the ball among the remaining contours; the search is
restricted to a region of interest around the predicted position (the whole frame when the
ball is lost). The centre is the sub-pixel centroid of the blob's foreground weights (for
a static background the weights are the anti-aliased difference from it, so an edge pixel
counts by how much ball it holds); for a blurred ball it is the mean position over the
exposure, i.e. the position at mid-exposure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ttrl.vision.config import DetectorConfig

_KERNEL = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
_SATURATED, _WHITE = np.array([250] * 3, dtype=np.uint8), np.array([255] * 3, dtype=np.uint8)


@dataclass(frozen=True)
class Detection:
    """What a detector reports for one frame.

    Attributes:
        found: a ball was detected.
        center: ``(u, v)`` sub-pixel centre [px] (NaN when not found).
        radius: ball radius [px] (the half width of a blur streak; NaN when not found).
        confidence: in [0, 1]: shape and size agreement, lowered by a rival blob, by the
            image border cutting the ball, or by distance from the prediction.
        reason: ``ok``, ``clipped`` (touching the border), ``ambiguous`` (a rival blob),
            ``no ball``, ``over-exposed``.
        roi: the ball was found in the region of interest (False: full frame).
    """

    found: bool
    center: tuple[float, float] = (math.nan, math.nan)
    radius: float = math.nan
    confidence: float = 0.0
    reason: str = "no ball"
    roi: bool = False


NO_BALL = Detection(False)


def check_frame(name: str, frame: object, shape: tuple[int, int] | None = None) -> np.ndarray:
    """``frame`` as an ``[H, W, 3]`` uint8 array (BGR), else ValueError naming ``name``."""
    if not isinstance(frame, np.ndarray):
        raise ValueError(
            f"{name}: expected a numpy array [H, W, 3] uint8, got {type(frame).__name__}"
        )
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"{name}: expected shape [H, W, 3] (BGR), got {list(frame.shape)}")
    if frame.dtype != np.uint8:
        raise ValueError(f"{name}: expected dtype uint8, got {frame.dtype}")
    if shape is not None and frame.shape[:2] != shape:
        raise ValueError(
            f"{name}: expected {shape[1]}x{shape[0]} (the background's size), "
            f"got {frame.shape[1]}x{frame.shape[0]}"
        )
    return frame


class BallDetector:
    """Detects the ball in the frames of one camera.

    Args:
        cfg: thresholds, background model, filters, ROI size.
        background: ``[H, W, 3]`` uint8 BGR frame without the ball (``background: static``);
            may also be set later with :meth:`set_background`.
    """

    def __init__(self, cfg: DetectorConfig | None = None, background: np.ndarray | None = None):
        self.cfg = DetectorConfig() if cfg is None else cfg
        lo, hi = self.cfg.hsv_range
        self._low, self._high = np.array(lo, dtype=np.uint8), np.array(hi, dtype=np.uint8)
        self.background: np.ndarray | None = None
        c = self.cfg.colour
        self._ball = None if c is None else np.array(c, dtype=np.float32)
        self._mog = None
        if self.cfg.background == "mog2":
            self._mog = cv2.createBackgroundSubtractorMOG2(
                history=self.cfg.mog2_history,
                varThreshold=self.cfg.mog2_var_threshold,
                detectShadows=False,
            )
        if background is not None:
            self.set_background(background)

    def set_background(self, frame: np.ndarray) -> None:
        """Use ``frame`` ([H, W, 3] uint8 BGR, no ball) as the static background."""
        self.background = check_frame("background", frame).copy()

    def detect(
        self,
        frame: np.ndarray,
        predicted: tuple[float, float] | None = None,
        expected_radius: float | None = None,
    ) -> Detection:
        """The ball in ``frame`` ([H, W, 3] uint8 BGR).

        Args:
            frame: the image.
            predicted: ``(u, v)`` [px] where the ball is expected: the ROI of
                ``roi_half`` around it is searched first, then the whole frame.
            expected_radius: expected radius [px] (from the predicted depth); blobs whose
                radius differs by more than ``radius_tolerance`` of it are rejected.

        Raises:
            ValueError: naming ``frame``, ``predicted`` or ``expected_radius`` for bad input,
                or ``background`` when ``static`` and none was set.
        """
        cfg = self.cfg
        shape = None if self.background is None else self.background.shape[:2]
        frame = check_frame("frame", frame, shape)
        if cfg.background == "static" and self.background is None:
            raise ValueError("background: 'static' background subtraction needs set_background()")
        if predicted is not None:
            try:
                pu, pv = (float(x) for x in predicted)
            except (TypeError, ValueError) as err:
                raise ValueError(f"predicted: expected (u, v) or None, got {predicted!r}") from err
            if not (math.isfinite(pu) and math.isfinite(pv)):
                predicted = None  # a lost prediction: search the whole frame
            else:
                predicted = (pu, pv)
        if expected_radius is not None:
            r = float(expected_radius)
            if not math.isfinite(r) or r <= 0:
                raise ValueError(f"expected_radius: expected a number > 0, got {expected_radius!r}")
            expected_radius = r
        fg_full = None
        if self._mog is not None:  # MOG2 learns from every whole frame
            fg_full = self._mog.apply(frame)
        h, w = frame.shape[:2]
        if predicted is not None:
            half = cfg.roi_half
            u0, v0 = max(int(predicted[0]) - half, 0), max(int(predicted[1]) - half, 0)
            u1, v1 = min(int(predicted[0]) + half + 1, w), min(int(predicted[1]) + half + 1, h)
            if u1 - u0 > 4 and v1 - v0 > 4:
                det = self._search(frame, fg_full, (u0, v0, u1, v1), predicted, expected_radius)
                if det.found or det.reason == "over-exposed":
                    return Detection(
                        det.found, det.center, det.radius, det.confidence, det.reason, True
                    )
        return self._search(frame, fg_full, (0, 0, w, h), predicted, expected_radius)

    # ------------------------------------------------------------------ one region
    def _search(
        self,
        frame: np.ndarray,
        fg_full: np.ndarray | None,
        box: tuple[int, int, int, int],
        predicted: tuple[float, float] | None,
        expected_radius: float | None,
    ) -> Detection:
        cfg = self.cfg
        u0, v0, u1, v1 = box
        img = frame[v0:v1, u0:u1]
        n_pix = img.shape[0] * img.shape[1]
        if cv2.countNonZero(cv2.inRange(img, _SATURATED, _WHITE)) > cfg.max_saturated * n_pix:
            return Detection(False, reason="over-exposed")
        bg, fg = None, None
        if cfg.background == "static":
            assert self.background is not None
            bg = self.background[v0:v1, u0:u1]
            diff = cv2.cvtColor(cv2.absdiff(img, bg), cv2.COLOR_BGR2GRAY)
            fg = cv2.inRange(diff, cfg.fg_threshold, 255)
        elif fg_full is not None:
            fg = fg_full[v0:v1, u0:u1]
        if fg is None:
            mask = cv2.inRange(cv2.cvtColor(img, cv2.COLOR_BGR2HSV), self._low, self._high)
        elif cv2.countNonZero(fg) > 0.25 * n_pix:  # most of it changed: colour everywhere
            mask = cv2.bitwise_and(
                fg, cv2.inRange(cv2.cvtColor(img, cv2.COLOR_BGR2HSV), self._low, self._high)
            )
        else:
            # Colour only where the foreground is: the HSV conversion of a whole 1280x800
            # frame costs more than the rest of the search together.
            mask = np.zeros_like(fg)
            blobs, _ = cv2.findContours(fg, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            for blob in blobs:
                x, y, bw, bh = cv2.boundingRect(blob)
                if bw * bh < cfg.min_area:
                    continue
                sl = np.s_[max(y - 1, 0) : y + bh + 1, max(x - 1, 0) : x + bw + 1]
                hsv = cv2.inRange(cv2.cvtColor(img[sl], cv2.COLOR_BGR2HSV), self._low, self._high)
                mask[sl] = cv2.bitwise_or(mask[sl], cv2.bitwise_and(fg[sl], hsv))
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _KERNEL)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        h, w = frame.shape[:2]
        cands: list[tuple[float, tuple[float, float], float, bool]] = []
        for c in contours:
            area = cv2.contourArea(c)
            if area < cfg.min_area or area > cfg.max_area:
                continue
            perim = cv2.arcLength(c, True)
            circ = 4.0 * math.pi * area / max(perim * perim, 1e-9)
            if circ < cfg.min_circularity:
                continue
            (_, _), (rw, rh), _ = cv2.minAreaRect(c)
            # The contour runs through the boundary pixels' centres: half a pixel inside.
            radius = 0.5 * min(rw, rh) + 0.5
            if not cfg.radius[0] <= radius <= cfg.radius[1]:
                continue
            score = min(1.0, circ / 0.75)
            if expected_radius is not None:
                rel = abs(radius - expected_radius) / expected_radius
                if rel > cfg.radius_tolerance:
                    continue
                score *= math.exp(-0.5 * (rel / (0.5 * cfg.radius_tolerance)) ** 2)
            x, y, bw, bh = cv2.boundingRect(c)
            centre = self._centroid(img, bg, c, mask, (x, y, bw, bh))
            if centre is None:
                continue
            cu, cv_ = centre[0] + u0, centre[1] + v0
            clipped = x + u0 <= 0 or y + v0 <= 0 or x + u0 + bw >= w or y + v0 + bh >= h
            if clipped:
                score *= 0.5  # the centroid of a cut ball is biased inwards
            if predicted is not None:
                d2 = (cu - predicted[0]) ** 2 + (cv_ - predicted[1]) ** 2
                score *= math.exp(-0.5 * d2 / (2.0 * cfg.roi_half) ** 2)
            cands.append((score, (cu, cv_), radius, clipped))
        if not cands:
            return NO_BALL
        cands.sort(key=lambda c: -c[0])
        score, centre, radius, clipped = cands[0]
        reason = "clipped" if clipped else "ok"
        if len(cands) > 1:
            # A rival blob: the confidence falls to half when the two are equally ball-like.
            score *= 1.0 - 0.5 * cands[1][0] / max(score, 1e-12)
            reason = "ambiguous"
        return Detection(True, centre, radius, float(min(max(score, 0.0), 1.0)), reason)

    def _centroid(
        self,
        img: np.ndarray,
        bg: np.ndarray | None,
        contour: np.ndarray,
        mask: np.ndarray,
        rect: tuple[int, int, int, int],
    ) -> tuple[float, float] | None:
        """Sub-pixel centre of one blob in region coordinates."""
        if bg is None:  # no background to compare with: binary mask moments
            m = cv2.moments(contour)
            if m["m00"] <= 0:
                return None
            return m["m10"] / m["m00"], m["m01"] / m["m00"]
        # The ball's coverage alpha of each pixel near the blob (its anti-aliased and
        # blurred rim included), from the blend model pixel = a ball + (1 - a) background:
        # the least-squares a over the colour channels, with the ball's colour from the
        # config (or the median of the blob's interior). Exact on any background, even one
        # that changes under the ball (table, line, floor), where a plain difference is not.
        x, y, bw, bh = rect
        hh, ww = mask.shape
        # The faint ends of a blur streak fall below the thresholds: the support reaches one
        # ball radius (the length of a streak's fading end) beyond the blob.
        pad = max(2, int(math.ceil(0.5 * min(bw, bh))))
        xa, ya = max(x - pad - 1, 0), max(y - pad - 1, 0)
        xb, yb = min(x + bw + pad + 1, ww), min(y + bh + pad + 1, hh)
        blob = np.zeros((yb - ya, xb - xa), dtype=np.uint8)
        cv2.drawContours(blob, [contour - np.array([xa, ya], dtype=contour.dtype)], -1, 255, -1)
        inner = cv2.erode(cv2.bitwise_and(blob, mask[ya:yb, xa:xb]), _KERNEL)
        f = img[ya:yb, xa:xb].astype(np.float32)
        b = bg[ya:yb, xa:xb].astype(np.float32)
        if self._ball is not None:
            ball = self._ball
        else:
            core = f[inner > 0] if cv2.countNonZero(inner) else f[blob > 0]
            if core.size == 0:
                return None
            ball = np.median(core, axis=0)
        d = ball - b
        alpha = ((f - b) * d).sum(-1) / np.maximum((d * d).sum(-1), 1.0)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pad + 1, 2 * pad + 1))
        support = cv2.dilate(blob, kernel) > 0
        wt = np.where(support, np.clip(alpha, 0.0, 1.0), 0.0).astype(np.float32)
        m = cv2.moments(wt)
        if m["m00"] <= 0:
            return None
        return m["m10"] / m["m00"] + xa, m["m01"] / m["m00"] + ya
