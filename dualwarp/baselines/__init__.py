"""Baseline action proposers: Random, Heuristic (the paper's rules), M-Where2Act."""
