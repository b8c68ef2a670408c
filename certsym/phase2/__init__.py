"""Phase 2, the weight set: intervals (numpy outward kernel), network_bounds (range, Jacobian),
leaf_tests, cover (k-d tree), mass (arb), radius (bisection, shaped boxes), unions (branch and
bound, sampled boxes), section (the weights section)."""
