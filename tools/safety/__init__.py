"""The safety campaign: fault injection, scenarios, safety-goal oracle and receive fuzzing."""
