"""The DNAP method's own pieces: the DNAP table, the per-trial signal chain, the profile,
the correctors' building blocks and the lateral model. docs/architecture.md lists them."""
