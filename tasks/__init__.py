"""tasks: the experiments of Srinivasan et al. 1999, their metrics and reference values."""
