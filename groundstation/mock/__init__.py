"""The mock drone: a simulated Crazyflie 2.1 with four 8x8 ToF sensors and a GAP9 deck.

``groundstation.mock.sim`` is the deterministic simulator (physics, sensors, clocks, the
"GAP9"); it has no sockets, threads or wall clock and is stepped by its caller with an
explicit time. The servers in this package (CRTP over UDP, CPX over TCP, faults, CLI) own the
threads and the real time and talk to the simulator only through
:class:`groundstation.mock.sim.Simulation`.
"""
