"""One-off measurements behind the committed results (policy saturation, stage-rule variants, the learner's
fingerprint, the Navigation 2 side-growth and Ant-bar probes); each writes under ``experiments/results/``."""
