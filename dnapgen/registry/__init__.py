"""The plugin side: hookspecs, the plugin manager (``dnapgen.plugins``), the contracts,
component construction and the conformance kit. docs/architecture.md lists them."""
