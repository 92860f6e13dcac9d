"""ramgen runtime: generated models, RAM and C-H controllers, plant simulation, CLI."""
__version__ = "0.1.0"
