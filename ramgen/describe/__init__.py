"""Robot descriptions: planar TOML and URDF readers -> one frozen, validated robot (no SymPy, no CasADi)."""
