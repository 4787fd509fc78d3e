"""The analysis stage: closed-loop simulation, validation of the C against the reference,
benchmarks, the Monte Carlo check of the chance constraints (4), the conformance campaign, plots."""
