"""The team over a network: each layer of Fig. 1 in its own process, on Eclipse Zenoh.

The paper's scheme is not centralized (Remarks 5 and 6): a controller per robot, a formation
controller for the prisms. This subpackage runs it that way:

- :mod:`mobman.deployment.messages`: the versioned wire format (state, reference, command,
  heartbeat, report, control), with timestamps and sequence numbers, keys under a prefix;
- :mod:`mobman.deployment.transport`: Zenoh sessions (loopback by default, endpoints, TLS and
  access control passed through) and the free-port choice;
- :mod:`mobman.deployment.network`: latency, jitter and loss at the sending side of a link,
  and the per-link statistics of the ``network`` summary block;
- :mod:`mobman.deployment.liveness`: liveliness tokens and the watch for lost nodes;
- :mod:`mobman.deployment.formation_node`, :mod:`mobman.deployment.robot_node`,
  :mod:`mobman.deployment.plant_node`: the nodes;
- :mod:`mobman.deployment.launcher`: ``deployment.mode = "zenoh"``: every node as its own
  process on one machine.

See docs/deployment.md.
"""

from mobman.deployment.messages import SCHEMA_VERSION, Message, MessageError, decode, encode
from mobman.deployment.transport import DeploymentError

__all__ = ["SCHEMA_VERSION", "DeploymentError", "Message", "MessageError", "decode", "encode"]
