"""Baseline action proposers: Random (:mod:`.random`), Heuristic (:mod:`.heuristic`, the paper's
rules), M-Where2Act (:mod:`.where2act`); their shared input and output types in :mod:`.common`."""
