"""RULA (McAtamney & Corlett 1993) on graphpose postures: the worksheet, the mapping, a surrogate.

Three layers, each usable alone:

1. **The worksheet** (:func:`worksheet`): the step measurements of a paper RULA worksheet
   (angles in degrees, yes/no adjustments, load) -> every intermediate score, batched over
   any leading axes. This is McAtamney L, Corlett EN, "RULA: a survey method for the
   investigation of work-related upper limb disorders", *Applied Ergonomics* 24(2):91-99,
   1993 (below: "the paper"), step by step:

   - upper arm (Figure 1): 1 for 20 deg extension to 20 deg flexion; 2 for more than 20 deg
     extension or 20-45 deg flexion; 3 for 45-90 deg; 4 for 90 deg or more; +1 shoulder
     raised, +1 upper arm abducted, -1 arm supported or operator leaning (the result is kept
     in Table A's range 1-6, so a supported arm in the first band stays at 1);
   - lower arm: 1 for 60-100 deg flexion; 2 for 0-60 or 100 deg or more; +1 working across
     the midline of the body or out to the side (range 1-3);
   - wrist: 1 neutral; 2 for 0-15 deg flexion or extension; 3 for 15 deg or more; +1
     deviated (radial or ulnar) (range 1-4); wrist twist: 1 mainly in mid-range, 2 at or
     near the end of the twisting range;
   - neck (Figure 2): 1 for 0-10 deg flexion; 2 for 10-20; 3 for 20 or more; 4 in
     extension; +1 twisted, +1 side-bent (range 1-6);
   - trunk: 1 sitting well supported with a hip-trunk angle of 90 deg or more; 2 for 0-20
     deg flexion; 3 for 20-60; 4 for 60 or more; +1 twisted, +1 side-bent (range 1-6);
   - legs: 1 legs and feet supported and the weight evenly balanced; 2 if not;
   - muscle use: +1 if the posture is mainly static (held longer than 1 min) or repeated
     more than 4 times a minute; force/load: 0 below 2 kg intermittent, 1 for 2-10 kg
     intermittent, 2 for 2-10 kg static or repeated and for more than 10 kg intermittent,
     3 for more than 10 kg static or repeated and for a shock or rapid build-up of force
     of any size. Loads below 2 kg score 0 whatever their pattern (the paper names only the
     intermittent case; graphpose's reading). Both are assessed for group A and group B;
   - score C = Table A + muscle + force (group A), score D = Table B + muscle + force
     (group B); the grand score is Table C at (min(C, 8), min(D, 7)): rows "8+", columns
     "7+";
   - action levels: 1 (grand score 1-2) acceptable if not maintained or repeated for long
     periods; 2 (3-4) further investigation needed, changes may be required; 3 (5-6)
     investigation and changes required soon; 4 (7) investigation and changes required
     immediately.

   Checked against the paper's own text (an OCR copy of its pages 93-96 stored at
   th4.ilovetranslation.com): the neck, trunk and leg bands, the force/load rules (including
   "the score is also 2 if the load is intermittent but more than 10 kg") and the meaning of
   the grand scores. The upper-arm, lower-arm and wrist bands are those of the paper's
   Figure 1 as every copy seen quotes them, except the Cornell worksheet (below), which
   prints +-15 deg instead of +-20 deg for the first upper-arm band; the OCR of Figure 1
   itself was not available. The muscle-use rule (1 minute, 4 times a minute) is the Cornell
   worksheet's wording; the widely shared worksheet with loads in pounds (pdfcoffee,
   studylib 25722857) says "held > 10 minutes", a copying error.

   **Band edges and the tolerance** (:attr:`RulaThresholds.band_tolerance_deg`, one rule for
   every angle band): each edge is moved away from the neutral position by the tolerance, so an
   angle scores in the band farther from neutral only once it is past the printed edge by that
   much; a value exactly on a (moved) edge scores in the band farther from neutral, and the
   neutral positions themselves (wrist straight, trunk upright, neck at 0) are closed on the
   neutral side. Tolerance 0 is the exact worksheet (``WorksheetInput``'s default); the mapping's
   default is :data:`BAND_TOLERANCE_DEG` (5 deg: a measured angle is never exactly on a neutral
   position and an estimate is uncertain by several degrees). docs/rula.md cites the worksheet
   for each choice.

   **Tables** (:data:`TABLE_A`, :data:`TABLE_B`, :data:`TABLE_C`). The intended source is
   the paper's Table 1 (Table A), Table 2 (Table B) and the grand-score table of its score
   sheet (Figure 3, Table C). The digits of those printed tables could NOT be read here: the
   stored copies of the paper (docslides, scribd 134583701, ilovetranslation) are OCR of the
   prose only. The cells below are the transcription that the independent copies found
   agree on, cell for cell: for Table A eight code transcriptions in public repositories
   (several citing the paper as their source; two may share an author); for Table B two
   complete and five partial code transcriptions and rows 1-4 of the Cornell worksheet; for
   Table C one code transcription (and every worksheet seen). Copies that disagree:

   - the Cornell University "RULA Employee Assessment Worksheet" (A. Hedge; the widely
     copied one, scribd 36693774), which also moves the upper-arm bands from +-20 to
     +-15 deg, prints a different Table A: upper arm 1 / lower arm 3 reads 2 3 2 3 3 3 4 4
     (here 2 3 3 3 3 3 4 4); 2/1 2 2 2 3 3 3 4 4 (here 2 3 3 3 3 4 4 4); 2/2 2 2 2 3 3 3 4 4
     (3 3 3 3 3 4 4 4); 2/3 2 3 3 3 3 4 4 5 (3 4 4 4 4 4 5 5); 3/1 2 3 3 3 4 4 5 5
     (3 3 4 4 4 4 5 5); 3/2 2 3 3 3 4 4 5 5 (3 4 4 4 4 4 5 5); 3/3 2 3 3 4 4 4 5 5
     (4 4 4 4 4 5 5 5); 4/1 and 4/2 3 4 4 4 4 4 5 5 (4 4 4 4 4 5 5 5); 4/3 3 4 4 5 5 5 6 6
     (4 4 4 5 5 5 6 6); 6/2 7 8 8 8 8 9 9 9 (8 8 8 8 8 9 9 9) -- read from an OCR of the
     worksheet, so the row alignment of that copy is itself uncertain;
   - one code transcription that also claims the paper: Table A 3/2 wrist 3 twist 2 = 5
     (here 4), 3/3 wrist 4 twist 2 = 6 (5), row 4/3 4 5 5 5 5 6 6 7 (4 4 4 5 5 5 6 6),
     row 6/1 7 8 7 8 7 8 8 9 (7 7 7 7 7 8 8 9), row 6/2 8 9 8 9 8 9 9 9 (8 8 8 8 8 9 9 9),
     and several Table B cells.

   Until someone compares them with a scan of the paper, treat Table A's cells in the rows
   above as unverified against the original (see the issue report).

2. **The mapping** from the 10-DOF posture to the worksheet (:func:`measure`,
   :func:`worksheet_input`), measured geometrically from the chain's landmarks and axes (not
   read off joint coordinates), in the thorax frame built from MidHip, Neck and RShoulder
   (``y`` MidHip -> Neck, ``z`` Neck -> RShoulder, ``x = y x z``):

   - upper arm: the humerus's elevation (RShoulder -> RElbow) from the trunk's downward axis,
     the plane of elevation deciding what it is: in front of or in the trunk's frontal plane
     it is flexion (forward, sideways or across the body alike, 0-180 deg, so an arm raised
     sideways scores as one raised forward); behind the frontal plane the elevation of its
     projection on that plane counts as flexion and its elevation behind the plane as
     extension, the higher band of the two counting. Both are continuous in the posture;
   - upper arm abduction: the elevation of the upper arm out of the sagittal plane toward
     the right (lateral) side; "abducted" at :attr:`RulaThresholds.abducted_deg` (20 deg,
     the edge of RULA's own neutral band, also ISO 11226's first limit for upper-arm elevation);
     adduction across the body is not abduction. "Shoulder raised" has no degree of
     freedom in the model and comes from the profile;
   - lower arm: the elbow angle between upper arm and forearm (RElbow -> RWrist), signed
     about the elbow's flexion axis; "across the midline": the wrist at or past the
     thorax's midsagittal plane by :attr:`RulaThresholds.across_midline_m` (0 m); "out to
     the side": the forearm swung laterally out of the upper arm's plane (the plane through
     the humerus nearest the sagittal) by :attr:`RulaThresholds.out_to_side_deg` (20 deg),
     so an abducted arm whose forearm points forward is counted once, as abducted (that
     plane is undefined only for a humerus pointing exactly sideways and horizontal);
   - wrist: the hand's long axis (RWrist -> Grasp) in the forearm frame (``x`` the wrist's
     flexion axis, ``y`` RWrist -> RElbow): flexion = its angle in the forearm's y-z plane
     (palm-ward positive), deviation = its elevation out of that plane (radial positive);
     "neutral" is ``|flexion|`` within the band tolerance; "deviated" at ``|deviation| >=``
     ``wrist_deviated_deg`` (10 deg);
   - wrist twist: the forearm's rotation about its long axis from the elbow's flexion axis
     to the wrist's deviation axis (0 = thumb-forward mid-position); "at or near the end of
     the range" at ``|twist| >= wrist_twist_end_deg`` (60 deg = 3/4 of the AAOS 80 deg
     pronation and supination ranges);
   - trunk (profile setting ``trunk="measured"``, the default): the thorax relative to the
     pelvis (chair) frame, decomposed as ISB's Z-X-Y (Wu et al. 2002): flexion,
     side-bending, twist; "twisted" at ``trunk_twisted_deg``, "side-bent" at
     ``trunk_side_bent_deg`` (10 deg each). With ``trunk="profile"`` the paper's study
     assumption (trunk vertical, untwisted) is used instead;
   - neck, shoulder raised, arm supported, legs, muscle use and force/load always come from
     the profile (:class:`RulaProfile`): the model has no neck and no scapula. Its defaults
     are the paper's study assumptions: seated, load under 2 kg intermittent, muscle use
     under 4 times per minute, neck (5 deg flexion: the 0-10 band, neck score 1) and trunk
     untwisted, legs and feet supported.

   All graphpose choices above are settings (:class:`RulaThresholds`, :class:`RulaProfile`).

3. **The surrogate** (:func:`surrogate_values`): a continuous, differentiable stand-in for
   the grand score, in the spirit of the authors' DULA, written on scalars of any
   :mod:`graphpose.model.ops` namespace (numpy arrays or CasADi SX, see
   :func:`surrogate_function`). Each band edge and each yes/no threshold becomes an
   algebraic sigmoid ``s(z) = (1 + z / sqrt(1 + z^2)) / 2`` of ``z = (x - edge) / width``
   (``width`` 2 deg for angles, 0.01 m for distances; ops has no ``exp``, and this sigmoid
   needs only ``sqrt``); the sigmoids give each step score a probability over its levels,
   and Tables A, B and C are then evaluated in expectation, so the result is the expected
   grand score if every measured quantity were blurred by the sigmoid's (Student-t, 2
   degrees of freedom) noise. It tends to the exact score as the widths go to zero. Profile
   inputs are used exactly. Distance to the exact grand score on 20,000 postures each (see
   tests/test_rula_surrogate.py; "agreement" = the rounded surrogate equals the exact score):

   ==============  =====================================  ======================================
   angle width     uniform within the joint limits        demo working posture +-10 deg
   ==============  =====================================  ======================================
   1 deg           mean abs. difference 0.09, agree 97%   0.11, 96%
   2 deg (default) 0.16, 93%                              0.19, 85%
   3 deg           0.21, 89%                              0.25, 76%
   5 deg           0.29, 82%                              0.35, 71%
   ==============  =====================================  ======================================

   The working posture sits on band edges (upper arm 40-54 deg across 45; wrist 5 deg on the
   neutral edge), which is where any blurring costs agreement. The surrogate is smooth
   except where the measurements themselves are not (the upper-arm plane of a humerus
   pointing exactly sideways).

Speed (bench/bench_rula.py, one core): the exact worksheet for 100,000 postures in about
90 ms (0.9 us per posture including the chain walk), the numpy surrogate in about 145 ms,
about 600 times faster per posture than calling the same scoring once per posture.
"""

from graphpose.ergonomics.posture import (
    MEASUREMENT_COLUMNS,
    Measurements,
    grand_score_distribution,
    measure,
    measurement_values,
    score_postures,
    worksheet_input,
)
from graphpose.ergonomics.surrogate import (
    SurrogateValues,
    surrogate_function,
    surrogate_scores,
    surrogate_values,
)
from graphpose.ergonomics.worksheet import (
    ACTION_LEVELS,
    BAND_TOLERANCE_DEG,
    SCORE_COLUMNS,
    TABLE_A,
    TABLE_B,
    TABLE_C,
    TABLE_SOURCE,
    RulaProfile,
    RulaThresholds,
    SurrogateSettings,
    WorksheetInput,
    WorksheetScores,
    action_level,
    force_score,
    lower_arm_position,
    neck_position,
    profile_description,
    summarize,
    table_a,
    table_b,
    table_c,
    time_weights,
    trunk_position,
    upper_arm_position,
    worksheet,
    wrist_position,
)

__all__ = [
    "TABLE_A",
    "TABLE_B",
    "TABLE_C",
    "TABLE_SOURCE",
    "ACTION_LEVELS",
    "BAND_TOLERANCE_DEG",
    "RulaProfile",
    "RulaThresholds",
    "SurrogateSettings",
    "WorksheetInput",
    "WorksheetScores",
    "SCORE_COLUMNS",
    "MEASUREMENT_COLUMNS",
    "Measurements",
    "upper_arm_position",
    "lower_arm_position",
    "wrist_position",
    "neck_position",
    "trunk_position",
    "force_score",
    "table_a",
    "table_b",
    "table_c",
    "action_level",
    "worksheet",
    "measurement_values",
    "measure",
    "grand_score_distribution",
    "worksheet_input",
    "score_postures",
    "time_weights",
    "summarize",
    "SurrogateValues",
    "surrogate_values",
    "surrogate_scores",
    "surrogate_function",
    "profile_description",
]
