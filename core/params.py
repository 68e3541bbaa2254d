"""Engine parameters: every threshold of the 2D stage in one frozen dataclass.

Defaults are the thesis values (chapter 4, sections 4.6-4.7) where the thesis
gives one, and documented engineering choices elsewhere.  Values that the
thesis states in pixels were measured on 640 x 480 images; they are stored
here *at that reference resolution* and converted for another image size with
:meth:`EngineParams.scaled`, which multiplies them by the ratio of image
diagonals (``hypot(w, h) / 800``).  Sizes that are not from the thesis
(morphology kernels, smoothing widths) are stored as fractions of the image
diagonal or of the medial-line length, so they need no conversion at all.

Parse once at the boundary (``EngineParams.from_mapping`` for a TOML table);
algorithms take the typed object, never a raw dict.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

METHODS = ("thesis", "default")
SKIN_FILTERS = ("thesis_hsv", "chroma", "adaptive", "none")
BACKGROUND_MODELS = ("mog2", "gaussian")
#: The switches of :class:`EngineParams` (true or false; not numbers).
_BOOL_FIELDS = (
    "skin_half_resolution",
    "arm_isolation",
    "skin_unmix_outline",
    "skin_edge_shadow_line",
    "skin_edge_skip_concave",
    "head_prior",
    "head_prior_template",
    "orient_torso",
)

#: Reference image size of the thesis' pixel thresholds (section 4.4: 640 x 480).
REFERENCE_SIZE = (640, 480)
REFERENCE_DIAGONAL = math.hypot(*REFERENCE_SIZE)  # 800 px


@dataclass(frozen=True)
class PixelParams:
    """Pixel-valued thresholds for one image size (see :meth:`EngineParams.scaled`).

    Attributes
    ----------
    image_size : (int, int)
        ``(width, height)`` these values are for.
    scale : float
        Ratio of this image's diagonal to the 640 x 480 reference diagonal.
    min_branch_px : float
        Minimum length of the longest medial branch (thesis: 100 px at 640 x 480).
    open_px, close_px : int
        Odd morphology kernel sizes (>= 1; 1 means no-op).
    min_component_px : int
        Smallest silhouette component kept, in pixels of area.
    """

    image_size: tuple[int, int]
    scale: float
    min_branch_px: float
    open_px: int
    close_px: int
    min_component_px: int


def _odd(x: float) -> int:
    n = max(1, int(round(x)))
    return n if n % 2 == 1 else n + 1


@dataclass(frozen=True)
class EngineParams:
    """Every threshold of the per-view 2D stage (thesis sections 4.6-4.7).

    Attributes
    ----------
    method : {"default", "thesis"}
        ``"thesis"`` runs exactly the thesis steps (figures 4.18-4.20): no
        prediction, no length-ratio elbow, nearest contour points.  ``"default"``
        adds the documented improvements of :mod:`limbscope.core.joints2d`.
    d_min : float
        Thesis D_min = 0.32: lower bound of the normalised second derivative of
        the medial line at an accepted joint (section 4.7, eq. 4.2).  With the
        definition of :func:`limbscope.core.medial.second_derivative`,
        ``D = 2 sin(theta / 2)`` at a corner of turning angle theta, so 0.32
        accepts corners sharper than 18.4 degrees (elbow angle below ~161.6).
    delta : float
        Thesis Delta = 0.078: the largest ``|D1 - D0|`` between consecutive
        frames in the derivative-based fallback (eq. 4.2).
    search_radius_frac : float
        Thesis R = 5 % of the medial line length (eq. 4.2 neighbourhood).
    min_branch_px_ref : float
        Thesis rule: the longest medial branch must be at least 100 px at
        640 x 480; scaled with the image diagonal by :meth:`scaled`.
    min_branch_radii : float
        Default method only: a branch of at least this many median limb
        radii also passes the length rule (about a third of an arm, as the
        thesis' 100 px were in its rig), so rigs where the subject is small
        in the image keep their arms.
    derivative_step_frac : float
        Step h of the second difference, as a fraction of the medial length.
        It must exceed the rounding of the medial line at the elbow (about one
        limb radius) and stay below the shorter segment.
    medial_smooth_frac : float
        Gaussian smoothing (sigma) of the medial polyline, fraction of its length.
    contour_smooth_frac : float
        Gaussian smoothing (sigma) of the contour before its derivative, as a
        fraction of the medial length.
    medial_target_radius_px : float
        The mask is downsampled for the skeleton until the limb radius is about
        this many pixels (speed; the medial line is mapped back to full resolution).
    background : {"mog2", "gaussian"}
        Background model: OpenCV MOG2 (the thesis used the KadewTraKuPong-Bowden
        mixture, ``cv2.bgsegm``, absent from opencv-headless; the thesis preset
        uses MOG2) or a per-pixel Gaussian with the same shadow test (default:
        about 5x faster; a background learned from a few static frames and then
        frozen has one mode per pixel, so the mixture buys nothing there).
    bg_var_threshold : float
        Squared Mahalanobis distance for a pixel to be foreground (MOG2 default 16).
    bg_min_sigma : float
        Floor of the per-pixel standard deviation (grey levels) of the Gaussian model.
    shadow_tau : float
        Shadow test: a pixel darker than the background by a brightness ratio in
        ``[shadow_tau, 1)`` with little colour change is shadow (MOG2 default 0.5).
    shadow_chroma : float
        Largest normalised colour distortion of a shadow pixel.
    skin_filter : {"adaptive", "chroma", "thesis_hsv", "none"}
        Skin model: ``thesis_hsv`` is eq. 4.1; ``chroma`` a luminance-independent
        hue/chroma prior; ``adaptive`` the prior refined per session by a Gaussian
        fitted in normalised (r, g) to the foreground's own skin pixels.
    skin_hue_min_deg, skin_hue_max_deg : float
        Hue range of the chroma prior (degrees, 0 = red, 60 = yellow).
    skin_min_chroma : float
        Minimum normalised chroma ``(max - min) / max`` of the prior.
    skin_max_chroma : float
        Maximum normalised chroma of the prior (rejects saturated paints/fabrics).
    skin_min_value : float
        Minimum ``max(R, G, B)`` (grey levels) for a pixel to have a usable colour.
    skin_mahalanobis : float
        Acceptance radius of the adapted (r, g) Gaussian (Mahalanobis units).
    skin_adapt_iterations : int
        Refinement iterations of the adaptive model.
    skin_min_samples : int
        Fewest prior-accepted foreground pixels to fit the adaptive model.
    skin_half_resolution : bool
        Classify skin at half resolution (4x fewer pixels); the outline against
        the background stays full resolution (see ``segment.skin_mask``).
    arm_isolation : bool
        Remove head and neck and pick the studied arm among the skin
        components (``segment.remove_head``, ``segment.isolate_arm``).  Off in
        the thesis preset, which uses the silhouette's largest component as
        the thesis used its silhouette; ``EngineParams.thesis(arm_isolation=True)``
        measures the thesis joint steps on our isolated arm.
    open_frac, close_frac : float
        Morphological opening / closing kernel sizes, fractions of the image diagonal.
    min_component_frac : float
        Smallest kept component area, fraction of the image area.
    head_top_frac, head_radius_ratio : float
        Head removal (:func:`limbscope.core.segment.remove_head`): the head
        centre is searched in the top ``head_top_frac`` of the trunk and
        accepted if its radius is ``head_radius_ratio`` times the limb radius.
    head_half_width_scale, neck_length_scale : float
        The removed head-and-neck band, in head radii: half-width, and
        depth below the head centre.
    head_cut_join_deg, head_cut_join_fill : float
        :func:`limbscope.core.segment.isolate_arm` joins again a limb the
        head removal cut in two (an upper arm passing under the face) when
        the two pieces' ends at the cut point at each other within
        ``head_cut_join_deg`` and the cut pixels fill at least
        ``head_cut_join_fill`` of the hull between the ends (0 degrees: off).
    head_trunk_ratio : float
        The trunk (torso, neck, head; not a raised hand) is the part of the
        person at least ``head_trunk_ratio`` limb radii thick; the head is
        searched at its top and removed only within it.
    head_prior, head_prior_ratio, head_prior_shift, head_prior_history : bool, float, float, int
        Per-view head prior (:class:`limbscope.core.joints2d.ViewTracker`):
        a head fit whose radius differs from the median of the last
        ``head_prior_history`` heads by more than ``head_prior_ratio`` or
        whose centre moved more than ``head_prior_shift`` prior radii is
        replaced by the thick point nearest the prior centre.
    head_prior_quorum, head_prior_frames : int
        The prior starts from the first ``head_prior_quorum`` successive heads
        that agree, and is dropped after ``head_prior_frames`` frames without
        a consistent head.
    head_prior_template : bool
        With the prior, remove only the head-and-neck skin of the last frame
        whose arm stayed clear of the face (moved to the prior centre), so a
        forearm across the face keeps what lies beyond the face's outline.
    prediction_radius_frac : float
        A predicted joint is used only if it lies within this fraction of the
        medial length from the medial line (default method).
    elbow_length_ratio : float
        Default method, straight arm: shoulder-elbow / shoulder-wrist length,
        0.186 / (0.186 + 0.146) = 0.56 from the segment lengths as fractions of
        height (upper arm 0.186 H, forearm 0.146 H; Drillis & Contini 1966, as
        tabulated in Winter, Biomechanics and Motor Control of Human Movement).
    wrist_min_depth_frac : float
        Convexity defects shallower than this fraction of the forearm radius are
        ignored when locating the wrist.
    wrist_min_offset_frac : float
        Defects nearer the elbow than this fraction of the forearm length are
        ignored (default method only; the thesis takes the nearest defects).
    """

    method: str = "default"
    d_min: float = 0.32
    delta: float = 0.078
    search_radius_frac: float = 0.05
    min_branch_px_ref: float = 100.0
    min_branch_radii: float = 6.0
    derivative_step_frac: float = 0.12
    medial_smooth_frac: float = 0.015
    contour_smooth_frac: float = 0.01
    medial_target_radius_px: float = 6.0
    background: str = "gaussian"
    bg_var_threshold: float = 16.0
    bg_min_sigma: float = 4.0
    shadow_tau: float = 0.5
    shadow_chroma: float = 0.08
    #: segment.rescue_shadowed_skin: least (r, g) * 255 shift from the background (400 = off)
    shadow_skin_min_shift: float = 6.0
    #: segment.rescue_shadowed_skin: the rescued pixels are opened with an ellipse of this
    #: size (pixels, odd, 1 = no opening; 0 = the clean-up's opening, ``open_frac``)
    shadow_rescue_open_px: int = 0
    skin_filter: str = "adaptive"
    skin_hue_min_deg: float = -25.0
    skin_hue_max_deg: float = 60.0
    skin_min_chroma: float = 0.04
    skin_max_chroma: float = 0.8
    skin_min_value: float = 12.0
    skin_mahalanobis: float = 3.5
    skin_adapt_iterations: int = 3
    skin_min_samples: int = 200
    skin_half_resolution: bool = True
    # skin
    #: segment_view runs segment.recover_skin_outline.  Off: it recovers the outline of very
    #: dark skin before light walls (arm pixels 0.75-0.86 -> 0.99-1.00 of the truth, dark-ring3
    #: phantom; coverage 64/55/56 -> 68/58/54 %, roll MAE 23.5 -> 17.7, elbow 8.8 -> 6.1 deg),
    #: but on very light skin before a light wall (light-lab4) the fuller masks gave worse
    #: joints downstream (radius -2.3 in, yaw max 193 deg), not yet understood
    skin_unmix_outline: bool = False
    #: segment.recover_skin_outline: band (fraction of the image diagonal) beyond the skin
    #: mask searched for mixed skin / background pixels, and the window of the local skin colour
    skin_edge_frac: float = 0.004
    #: segment.recover_skin_outline: least skin fraction alpha of a mixed pixel (0.5: majority)
    skin_edge_min_alpha: float = 0.5
    #: segment.recover_skin_outline: most alpha (beyond 1: darker than the nearby skin, shade)
    skin_edge_max_alpha: float = 1.5
    #: segment.recover_skin_outline: most distance from the skin-background line: this
    #: fraction of |s - b| plus skin_edge_noise grey levels (sensor noise, about 3 sigma)
    skin_edge_max_residual: float = 0.15
    skin_edge_noise: float = 6.0
    #: segment.recover_skin_outline: least |skin - background| (BGR grey levels) to unmix
    skin_edge_min_contrast: float = 20.0
    #: segment.recover_skin_outline: a pixel within skin_edge_noise of the background's shadow
    #: segment (its colour scaled by shadow_tau..1) is not given back (it may be a cast shadow)
    skin_edge_shadow_line: bool = False
    #: segment.recover_skin_outline: pixels the closing of the skin by the band's disc adds
    #: (between two skin parts) are not given back
    skin_edge_skip_concave: bool = False
    arm_isolation: bool = True
    #: segment.split_limbs: a skeleton branch is a limb when this many junction radii long
    limb_branch_radii: float = 2.5
    #: segment.split_limbs: most turn (deg) of one limb through a junction (an elbow at a contact)
    limb_turn_deg: float = 60.0
    open_frac: float = 0.004
    close_frac: float = 0.01
    min_component_frac: float = 0.001
    head_top_frac: float = 0.15
    head_radius_ratio: float = 1.2
    head_half_width_scale: float = 1.5
    neck_length_scale: float = 1.8
    #: segment.isolate_arm: a component the head removal cut off the chosen one is joined
    #: again when their ends at the cut point at each other within this angle (deg; 0: off).
    #: Opt-in (0 here; 45 measured): it fixes the 2D arm where an upper arm passes under the
    #: face (held elbow session, cam1/cam2: shoulder, elbow, wrist within ~10 px instead of a
    #: stub; coverage S/E/W 53/44/38 -> 89/76/71 %), but the held pitch-45 rows it fills come
    #: out 7-48 deg off (cam0's foreshortened elbow and cam3's end-on shoulder, wrong before
    #: too, now reach the fusion); motion default 96/89/90 -> 96/89/92 % with 4 new elbow
    #: frames 23 deg off, dark-ring3 66/56/65 -> 66/55/60 (common-frame yaw 9.3 -> 10.0),
    #: light-lab4 unchanged (53/59/57 -> 53/60/57).
    #: Measured (the larger of the two ends' angles): an upper arm cut under the face in the
    #: held elbow session 0-20 (straight arm), 23-43 (elbow bent inside the band); the other
    #: arm or a neck strip beside the chosen arm 48-84; 40-55 also holds true joins whose
    #: chosen piece ends at the elbow (no forearm behind its cut end to point with)
    head_cut_join_deg: float = 0.0
    #: ... and at least this fraction of the two ends' convex hull, outside the two
    #: components, is skin the head removal took.  Measured: true joins 0.70-1.0 (default,
    #: held elbow, dark-ring3), false ones (a raised arm to the other arm's shoulder across
    #: the collar, dark-ring3 cam0, light-lab4 cam0/cam1) 0.27-0.58
    head_cut_join_fill: float = 0.65
    #: segment.remove_head: the trunk (head, neck, torso) is the part of the person this many
    #: limb radii thick that holds its thickest point; the head is searched at its top
    head_trunk_ratio: float = 1.0
    #: ViewTracker / segment.remove_head: a per-view head prior carried between frames (the
    #: median centre and radius of the recent consistent heads): a head fit far from it (a
    #: forearm across the face swells the fitted circle, a hand raised over the head is taken
    #: for it) is replaced by the foreground's thick point nearest the prior centre.  Not in
    #: the thesis (which keeps the whole silhouette).  Opt-in: on the motion phantoms
    #: (2D stage of dd21af8 + this) coverage S/E/W default 89/88/80 -> 92/91/82 % with the
    #: common frames' maxima yaw 9.2 -> 9.0, roll 14.7 -> 11.7, elbow 5.7 -> 5.1 (pitch
    #: 7.3 -> 8.2); dark-ring3 62/57/58 -> 72/68/48 %, yaw MAE 10.2 -> 8.0, roll 30.4 -> 10.5,
    #: humerus +1.17 -> +0.51 in; but light-lab4 52/58/48 -> 61/29/52 % (35 frames estimated,
    #: 86 before; humerus +0.54 -> +2.76 in), not yet understood; and the 2D stage costs
    #: about 18 % more CPU
    head_prior: bool = False
    #: a fitted head is consistent with the prior when its radius is within this ratio of
    #: the prior's (either way) ...  (default phantom, dd21af8: a free head's radius varies
    #: by 5 % between frames; a forearm across the face swells it by 15-45 %)
    head_prior_ratio: float = 1.15
    #: ... and its centre within this many prior radii of the prior centre (free head: 0.1)
    head_prior_shift: float = 0.25
    #: the prior is the median of this many recent consistent heads (centres: also the heads
    #: found near the prior)
    head_prior_history: int = 15
    #: the prior is made of the first this many successive heads that agree (within
    #: head_prior_ratio and head_prior_shift of their median): light-lab4's first frame,
    #: the foreground still settling, fits a head 0.7 times the later ones
    head_prior_quorum: int = 5
    #: the prior is dropped after this many frames without a consistent head (the person
    #: left or turned; a wrong prior is not kept for good)
    head_prior_frames: int = 60
    #: with the prior, only the head-and-neck skin removed in the last frame whose arm stayed
    #: clear of the face (moved to the prior centre) is removed: a forearm across the face
    #: keeps its parts beyond the face's outline
    head_prior_template: bool = True
    prediction_radius_frac: float = 0.15
    elbow_length_ratio: float = 0.56
    wrist_min_depth_frac: float = 0.12
    wrist_min_offset_frac: float = 0.25
    #: joints2d._orient, default method: the torso cue -- the end of the arm silhouette that
    #: runs into non-skin foreground (shirt, trunk) is the shoulder's (joints2d._end_contacts);
    #: it overrules a view's recent shoulders that it keeps contradicting.  Off (opt-in): on
    #: the motion sessions (fusion as of dd21af8) default and dark-ring3 give identical
    #: figures; light-lab4 cov 52/58/48 -> 52/58/54 %, max yaw 25.0 -> 21.4, roll 33.7 ->
    #: 15.8 deg, but on the 62 frames both estimate yaw MAE 3.20 -> 3.48, pitch 1.55 -> 1.65,
    #: and radius -0.21 -> +0.74 in: not shown better overall (2D labels: 135 -> 39 of 828
    #: light-lab4 view-frames with the shoulder end wrong)
    orient_torso: bool = False
    #: torso cue: width of the band just outside the silhouette, in median limb radii
    orient_torso_band_frac: float = 1.0
    #: torso cue: the band is taken within this many limb radii of each end point
    orient_torso_reach_frac: float = 2.0
    #: torso cue: the non-skin foreground is opened by a disc this many limb radii across
    #: (fingers, mixed edge pixels and specks are thinner than the limb, a trunk is not)
    orient_torso_open_frac: float = 1.0
    #: torso cue: decisive when one end's band is at least this fraction body (more than half
    #: of it: the trunk; a hand lying on the trunk was measured at 0.15-0.5 on the phantoms)...
    orient_torso_min: float = 0.5
    #: ...and the other end's at most this fraction of it (0.25 / 0.5 let hands on the trunk
    #: flip views: 80 frames wrong against 39 on light-lab4 motion, 79 against 7 on dark-ring3)
    orient_torso_ratio: float = 0.2
    #: torso cue: frames in a row it may contradict the view's recent shoulders before it
    #: wins and they restart (fusion's RELABEL_PATIENCE for the views' labels, likewise 5)
    orient_torso_patience: int = 5

    def __post_init__(self) -> None:
        _choice(self, "method", METHODS)
        _choice(self, "skin_filter", SKIN_FILTERS)
        _choice(self, "background", BACKGROUND_MODELS)
        for name in _BOOL_FIELDS:
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"EngineParams.{name}: expected true or false, got {getattr(self, name)!r}"
                )
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, str) or f.name in _BOOL_FIELDS:
                continue
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"EngineParams.{f.name}: expected a finite number, got {v!r}")
        positive = (
            "d_min",
            "delta",
            "search_radius_frac",
            "min_branch_px_ref",
            "min_branch_radii",
            "derivative_step_frac",
            "medial_target_radius_px",
            "bg_var_threshold",
            "bg_min_sigma",
            "skin_mahalanobis",
            "prediction_radius_frac",
            "elbow_length_ratio",
            "head_radius_ratio",
            "head_half_width_scale",
            "neck_length_scale",
            "head_trunk_ratio",
            "head_prior_shift",
            "limb_branch_radii",
            "limb_turn_deg",
            "skin_edge_max_alpha",
            "skin_edge_max_residual",
            "skin_edge_noise",
            "orient_torso_band_frac",
            "orient_torso_reach_frac",
            "orient_torso_open_frac",
            "orient_torso_min",
        )
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"EngineParams.{name}: must be > 0, got {getattr(self, name)!r}")
        fractions = (
            "medial_smooth_frac",
            "contour_smooth_frac",
            "open_frac",
            "close_frac",
            "min_component_frac",
            "wrist_min_depth_frac",
            "wrist_min_offset_frac",
            "elbow_length_ratio",
            "skin_min_chroma",
            "skin_max_chroma",
            "skin_edge_frac",
            "skin_edge_min_alpha",
            "orient_torso_ratio",
            "head_cut_join_fill",
        )
        for name in fractions:
            if not 0 <= getattr(self, name) < 1:
                raise ValueError(
                    f"EngineParams.{name}: must be in [0, 1), got {getattr(self, name)!r}"
                )
        if not 0 <= self.head_cut_join_deg < 90:
            raise ValueError(
                "EngineParams.head_cut_join_deg: must be in [0, 90), "
                f"got {self.head_cut_join_deg!r}"
            )
        k = self.shadow_rescue_open_px
        if isinstance(k, bool) or not isinstance(k, int) or k < 0 or (k > 0 and k % 2 == 0):
            raise ValueError(
                f"EngineParams.shadow_rescue_open_px: expected 0 or an odd size >= 1, got {k!r}"
            )
        if not 0 < self.shadow_tau < 1:
            raise ValueError(f"EngineParams.shadow_tau: must be in (0, 1), got {self.shadow_tau!r}")
        if self.derivative_step_frac >= 0.5:
            raise ValueError(
                "EngineParams.derivative_step_frac: must be < 0.5, "
                f"got {self.derivative_step_frac!r}"
            )
        if self.skin_hue_min_deg >= self.skin_hue_max_deg:
            raise ValueError("EngineParams.skin_hue_min_deg: must be below skin_hue_max_deg")
        if self.skin_min_chroma >= self.skin_max_chroma:
            raise ValueError("EngineParams.skin_min_chroma: must be below skin_max_chroma")
        if self.head_prior_ratio <= 1:
            raise ValueError(
                f"EngineParams.head_prior_ratio: must be > 1, got {self.head_prior_ratio!r}"
            )
        for name in ("head_prior_history", "head_prior_quorum", "head_prior_frames"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"EngineParams.{name}: must be an integer >= 1, got {v!r}")
        for name in ("skin_adapt_iterations", "skin_min_samples", "orient_torso_patience"):
            v = getattr(self, name)
            if int(v) != v or v < 0:
                raise ValueError(f"EngineParams.{name}: must be a non-negative integer, got {v!r}")

    # ------------------------------------------------------------------ presets
    @classmethod
    def thesis(cls, **overrides: Any) -> EngineParams:
        """The thesis configuration: ``method="thesis"`` (figures 4.18-4.20), MOG background.

        The skin filter is the luminance-independent chroma prior, not eq. 4.1:
        eq. 4.1 as printed rejects every skin tone of the Monk scale but one
        and the whole arm of the phantom (0 % coverage on ``motion``), so a
        thesis run with it measures nothing.  ``EngineParams.thesis(skin_filter=
        "thesis_hsv")`` gives the literal rule.
        """
        base = {
            "method": "thesis",
            "skin_filter": "chroma",
            "background": "mog2",
            "arm_isolation": False,
        }
        base.update(overrides)
        return cls(**base)

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any]) -> EngineParams:
        """Parse a mapping (e.g. a TOML table), rejecting unknown keys by name.

        Raises
        ------
        ValueError
            Naming the unknown or invalid field.
        """
        known = {f.name for f in fields(cls)}
        for key in table:
            if key not in known:
                raise ValueError(f"EngineParams: unknown field {key!r}")
        return cls(**dict(table))

    def with_(self, **changes: Any) -> EngineParams:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    # ------------------------------------------------------------------ pixels
    def scaled(self, image_size: tuple[int, int]) -> PixelParams:
        """Pixel thresholds for an image of ``image_size = (width, height)``.

        The thesis' 100-pixel branch rule is multiplied by
        ``hypot(w, h) / hypot(640, 480)``; the relative sizes are multiplied by
        the diagonal.
        """
        w, h = (int(v) for v in image_size)
        if w <= 0 or h <= 0:
            raise ValueError(f"image_size: expected positive (width, height), got {image_size!r}")
        diag = math.hypot(w, h)
        s = diag / REFERENCE_DIAGONAL
        return PixelParams(
            image_size=(w, h),
            scale=s,
            min_branch_px=self.min_branch_px_ref * s,
            open_px=_odd(self.open_frac * diag),
            close_px=_odd(self.close_frac * diag),
            min_component_px=max(1, int(round(self.min_component_frac * w * h))),
        )


def _choice(p: EngineParams, name: str, allowed: tuple[str, ...]) -> None:
    v = getattr(p, name)
    if v not in allowed:
        raise ValueError(
            f"EngineParams.{name}: invalid value {v!r}; "
            f"allowed values are {', '.join(map(repr, allowed))}"
        )
