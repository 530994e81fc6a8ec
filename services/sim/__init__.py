"""The simulated workspace (PyBullet): importing the package imports pybullet without its banner."""

from services.sim.quiet import c_output_to_devnull

with c_output_to_devnull():
    import pybullet  # noqa: F401 - the first import prints "pybullet build time: ..." to the C stderr
