"""Study code behind the scripts (``results.py``, ``benchmark.py`` with its sections in
``benchmarks``): not part of the library.

Importable as ``studies`` when ``scripts/`` is on the path: a script run from it has it, and the
test suite adds it through pytest's ``pythonpath`` setting.
"""
