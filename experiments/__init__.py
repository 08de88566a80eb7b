"""The paper's experiments and the project's studies, built on sim, policies and preference.

Nothing in the libraries or the server imports this package (tests/test_layering.py).
"""
