"""From a profile to trials: the plan and its seeds, the population, synthetic subjects,
distributed runs, 2-D paths and articulated plants. docs/architecture.md lists them."""
