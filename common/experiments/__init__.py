"""The paper's experiments in simulation (``veg experiment``)."""
