"""The named choices of the encoder, defined once for the encoder, the CLI and run configs
(a light module: the CLI imports it without the encoder's dependencies)."""

EFFORTS = {"default": 19, "fast": 1}          # effort -> its zstd level (17 is 1.2-1.9x faster, up to 7% larger at 1e-2;
# fast: level 1 is 1.5x faster than 3 with long-distance matching, within +-3% on the classic payloads)
TOPOLOGY_LEVELS = {"default": 19, "fast": 3}  # effort -> zstd level of its topology records (3: on horse
# ~1.1 ms less than 9, which was 8% of a fast encode; fast files +0.1-0.8% on the classic meshes)
PREDICTORS = ("delta", "velocity", "affine")  # inter-frame predictors the plan search may pick
MODES = ("bounded", "interpolate")            # bounded: every frame within the tolerance
