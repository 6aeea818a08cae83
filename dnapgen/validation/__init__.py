"""Is this population human: the report (``dnapgen.report``) and its parts, the motion
metrics and the 2-D section. docs/architecture.md lists them."""
