"""The link between the topside and the robot: the line protocol, its transports and the scaled clock.

Used by both ends: :mod:`kbctrl.link` (the topside: planner, MPC and estimator against a
robot) and :mod:`kbctrl.robot` (the simulated robot). docs/protocol.md documents the
messages. Nothing here needs pyserial until a serial link is opened.
"""
from kbctrl.comms.clock import Clock
from kbctrl.comms.protocol import Ack, Command, Error, Fix, Heartbeat, ProtocolError, State, decode
from kbctrl.comms.transport import Endpoint, open_transport, parse_endpoint, wait_readable

__all__ = ["Clock", "Ack", "Command", "Error", "Fix", "Heartbeat", "ProtocolError", "State", "decode", "Endpoint",
           "open_transport", "parse_endpoint", "wait_readable"]
