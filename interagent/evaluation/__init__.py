"""Evaluation: interaction tests, the text-motion evaluator, the paper's metrics and tables."""
