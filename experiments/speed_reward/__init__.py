"""Issue 29: what SPEC §4's reward asks for at strong social terms (plan: ``PLAN.md``).

    python -m experiments.speed_reward run --out experiments/speed_reward
    python -m experiments.speed_reward report --out experiments/speed_reward
"""
