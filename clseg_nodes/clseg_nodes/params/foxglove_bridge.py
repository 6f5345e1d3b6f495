"""Parameters of clseg_nodes/foxglove_bridge."""
from clseg_nodes.params import Param, ParamTable

PARAMS = ParamTable("foxglove_bridge", [
    Param("host", "127.0.0.1", "Address the WebSocket server binds to", read_only=True,
          doc="`0.0.0.0` to reach it from another machine (the Foxglove app on a laptop)."),
    Param("port", 8765, "WebSocket port (0 = any free port, logged)", read_only=True, range=(0, 65535)),
    Param("max_image_rate", 10.0, "Most images per second forwarded per image topic (0 = all)", range=(0.0, 1000.0),
          doc="Each forwarded 320x240 image costs a conversion and about 230 kB on the socket."),
    Param("with_overlay", True, "Subscribe to segmentation/overlay", read_only=True,
          doc="The segmentation node computes the overlay only while someone subscribes."),
])
