"""What dnapgen reads and writes: the output seam (outputs), the exporters' common parts
(export) and recorded trials (recording). docs/architecture.md lists what each module owns."""
