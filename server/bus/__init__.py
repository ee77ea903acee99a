"""The ground station's one seam for I/O: the :class:`~server.bus.base.Bus` protocol, its Zenoh and
in-memory implementations (DESIGN §1, §4).
"""
