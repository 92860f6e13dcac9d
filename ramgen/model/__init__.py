"""A derived robot model as the runtime sees it: manifest, CasADi Functions, layouts, physical values."""
