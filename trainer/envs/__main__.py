"""``python -m trainer.envs``: print the env feature table of docs/spec.md section 3."""

from trainer.envs import feature_table

print(feature_table(), end="")
