"""Sample-success-rate evaluation of action proposers on seeded configurations (the paper's Table 1).

:mod:`.methods` wraps every proposer (Random, Heuristic, M-Where2Act, DualAfford with and without
collaborative adaptation) behind one ``propose(obs, generator=)`` call; :mod:`.protocol` draws the
configurations and runs every method on the same ones; :mod:`.report` writes the Markdown and CSV
tables and the bar chart; :mod:`.cli` is ``dualwarp evaluate``.
"""
