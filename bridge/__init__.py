"""The formation bridge: the paper's controller (``bridge.control``), one agent per robot, the platform
seam (``bridge.platform``), the runtime and ``formation-bridge``."""
