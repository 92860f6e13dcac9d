"""Generation-time derivation of ramgen's models (SymPy -> CasADi -> C99).

Installed as ``ramgen.derive`` (the folder ``derive/`` of the checkout).  Run as
``ramgen generate ROBOT.toml ... --out DIR`` (``make generate``); the runtime imports
this package only for that command.
"""
