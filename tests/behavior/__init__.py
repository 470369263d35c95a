"""Behaviour-learning tests (a package, so that test_adapters.py does not clash with tests/capture's)."""
