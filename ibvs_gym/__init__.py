"""ibvs-gym: a Gymnasium benchmark for learned versus analytic visual servoing."""

__version__ = "0.1.0"
