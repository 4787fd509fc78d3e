"""The problem stage: the spec (TOML or Python) checked once into one frozen ``Problem``, the
sensing-model expressions, the built-in examples and the random problem family."""
