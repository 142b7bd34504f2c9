"""The learner's defaults that ``teleop learn --help`` shows, in a module that imports nothing:
the verb's parser reads them here so that ``--help`` loads neither numpy nor scipy
(``learner.segment.SegmentConfig`` and ``learner.aog.InductionConfig`` default to them)."""

#: A re-grasp this soon after a release can be a slip, ns (``SegmentConfig.slip_gap_ns``).
SLIP_GAP_NS = 1_000_000_000
#: ... if this close to where the hand let go or first grasped, m (``SegmentConfig.slip_distance_m``).
SLIP_DISTANCE_M = 0.05
#: Deviating demonstrations rarer than this share are set aside (0: all kept;
#: ``InductionConfig.min_support``).
MIN_SUPPORT = 0.0
