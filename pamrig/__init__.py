"""pamrig: run, record and analyze experiments on pneumatic-muscle rigs."""

__version__ = "0.1.0"
