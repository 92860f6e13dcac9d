"""Generation-time derivation of ramgen's models (SymPy -> CasADi -> C99).

Run as ``python -m derive ROBOT.toml ...`` (``make generate``).  The runtime package
``ramgen`` never imports this package.
"""
