"""pamrig: run, record and analyse experiments on pneumatic-muscle rigs."""

__version__ = "0.1.0"
