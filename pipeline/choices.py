"""The named choices of the encoder, defined once for the encoder, the CLI and run configs
(a light module: the CLI imports it without the encoder's dependencies)."""

# effort -> the zstd level of its streams. default: the fast probe's plan over chosen lattice
# points (pipeline/rdo.py), at level 1 (3-9 were no smaller over those points, and slower);
# best: every plan by trial at 19 (17 is 1.2-1.9x faster, up to 7% larger at 1e-2); fast: the
# probe's plan over the nearest points (level 1 is 1.5x faster than 3 with long-distance
# matching, within +-3% on the classic payloads)
EFFORTS = {"default": 1, "fast": 1, "best": 19}
# effort -> zstd level of its topology records (fast 3: on horse ~1.1 ms less than 9, which was
# 8% of a fast encode, files +0.1-0.8%; default 15: within 0.4% of 19 at a third of its time)
TOPOLOGY_LEVELS = {"default": 15, "fast": 3, "best": 19}
# effort -> the windows of corner copies its topology records try (stages/corners.py), beside
# the index deltas of format 1.0
CORNER_WINDOWS = {"default": (16, 127), "fast": (16,), "best": (8, 16, 32, 127)}
PROBED = ("default", "fast")    # efforts whose chunks the fast probe plans (bit costs, no affine)
CHOOSING = ("default", "best")  # efforts that choose lattice points within the bound
PREDICTORS = ("delta", "velocity", "affine")  # inter-frame predictors the plan search may pick
MODES = ("bounded", "interpolate")            # bounded: every frame within the tolerance
