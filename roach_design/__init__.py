"""roach-design: design-space exploration of connection mechanisms for cooperating millirobots."""

from roach_design.design import Design, DesignError

__all__ = ["Design", "DesignError"]
__version__ = "0.1.0"
