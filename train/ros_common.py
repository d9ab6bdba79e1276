"""What the two ROS 2 nodes share: importing rclpy with a clear message when it is missing, their
parameters, and the environment that keeps a simulation's traffic on this machine."""

import math
from types import SimpleNamespace

# Discovery and data on the loopback interface only: Jazzy reads the first, older distributions the second.
LOCALHOST_ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_LOCALHOST_ONLY": "1"}
INSTALL_HINT = "make venv ROS=1 (or pip install -e '.[ros]'): ROS 2 Jazzy's rclpy and messages as wheels"


class RosStartError(RuntimeError):
    """A node that cannot start: the one line it prints."""


def import_ros() -> SimpleNamespace:
    """rclpy, its node and signal options, and the message types the nodes use."""
    try:
        import rclpy
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import LaserScan
    except ImportError as error:
        raise RosStartError(f"rclpy is not installed ({error}); {INSTALL_HINT}") from None
    return SimpleNamespace(
        rclpy=rclpy,
        Node=Node,
        SignalHandlerOptions=SignalHandlerOptions,
        PoseStamped=PoseStamped,
        Odometry=Odometry,
        Twist=Twist,
        LaserScan=LaserScan,
    )


def exit_on_help(argv, doc: str, defaults: dict) -> None:
    """For -h/--help, print the node's usage (its docstring and its parameters with their defaults)
    and exit as argparse does: before rclpy, so it works without the ros extra."""
    import sys

    words = sys.argv[1:] if argv is None else list(argv)
    if {"-h", "--help"} & set(words):
        print(doc.strip())
        print("\nparameters (--ros-args -p name:=value):")
        for name, default in defaults.items():
            print(f"  {name}:={default!r}")
        raise SystemExit(0)


def declare(node, defaults: dict) -> dict:
    """The node's parameters (`--ros-args -p name:=value`), each taken as its default's type (so
    `rate:=100` is as good as `rate:=100.0`); RosStartError naming one that is not."""
    from rcl_interfaces.msg import ParameterDescriptor

    values = {}
    for name, default in defaults.items():
        value = node.declare_parameter(name, default, ParameterDescriptor(dynamic_typing=True)).value
        kind = type(default)
        try:
            if kind is str and not isinstance(value, str) or kind in (int, float) and isinstance(value, (str, bool)):
                raise ValueError
            values[name] = kind(value)
        except (TypeError, ValueError):
            raise RosStartError(f"{name}:={value!r}; allowed: a {kind.__name__}") from None
    return values


def quaternion_of(yaw: float) -> tuple:
    """(x, y, z, w) of a rotation by yaw about z."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def run_node(name: str, defaults: dict, make, argv=None) -> int:
    """Start rclpy with signals of its own (SIGINT and SIGTERM only set a flag, so nothing is raised
    mid-callback and the node can send its last message), make the node (`make(ros, node, params)`
    -> an object with `done`, `stop(reason)` and `close()`; RosStartError: the one line to print),
    spin it until it is done or signalled, close it. -> the exit status."""
    import signal
    import sys

    try:
        ros = import_ros()
    except RosStartError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    ros.rclpy.init(args=argv, signal_handler_options=ros.SignalHandlerOptions.NO)
    signals = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: signals.append(signum))
    node = ros.Node(name)
    try:
        running = make(ros, node, declare(node, defaults))
    except RosStartError as error:
        print(f"error: {error}", file=sys.stderr)
        node.destroy_node()
        ros.rclpy.shutdown()
        return 2
    try:
        while ros.rclpy.ok() and not running.done and not signals:
            ros.rclpy.spin_once(node, timeout_sec=0.005)
    finally:
        if signals and not running.done:
            running.stop(f"signal {signal.Signals(signals[0]).name}")
        running.close()
        for _ in range(5):  # let the last messages leave before the context goes
            ros.rclpy.spin_once(node, timeout_sec=0.01)
        node.destroy_node()
        ros.rclpy.shutdown()
    return 0
