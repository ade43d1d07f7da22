"""Evaluation: closed-loop rollouts, the paper's metrics and tables, barrier diagnostics."""
