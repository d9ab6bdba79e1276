"""The exported policy as the robot runs it: an onnxruntime session with one thread, and the checks
an observation passes before it reaches the network (a NaN from a lost tracker must stop the
robot with a message, not drive it). Needs onnxruntime only, never torch or JAX.

    policy = OnnxPolicy("runs/<run>/policy.onnx")
    action = policy.act(obs)      # obs (49,) or (n, 49) -> (n, 3): duration s, V m/s, steering rad
"""

import json

import numpy as np

from vtsrl.policy import PolicyFileError

# The 49 floats the policy reads, as LimoEnv.observe builds them (tests hold the two together).
# Map frame: metres, origin at the centre of the 3 x 3 m map. Positions are divided by 1.5.
OBS_LAYOUT = (
    {"slice": [0, 2], "name": "position", "meaning": "robot x, y in the map frame (m) / 1.5"},
    {"slice": [2, 4], "name": "goal", "meaning": "goal x, y in the map frame (m) / 1.5"},
    {"slice": [4, 5], "name": "velocity", "meaning": "linear velocity (m/s)"},
    {"slice": [5, 6], "name": "heading", "meaning": "heading (rad) wrapped to [-pi, pi), / pi"},
    {
        "slice": [6, 7],
        "name": "last_duration",
        "meaning": "duration of the previous command (s), (D - d_min) / (d_max - d_min); 0 at the episode start",
    },
    {
        "slice": [7, 9],
        "name": "last_command",
        "meaning": "previous command as executed, clipped to [-1, 1]: V_target (m/s), steering (rad); 0 at the start",
    },
    {
        "slice": [9, 49],
        "name": "lidar",
        "meaning": "20 lidar hit points x0, y0, x1, y1, ... in the map frame (m) / 1.5; ray k at heading + k * 18 deg "
        "(counter-clockwise); a ray with no return reports the point at 4 m",
    },
)


class ObservationError(ValueError):
    """An observation the policy must not act on; the message names the entry and what is wrong."""


def observation_entry(index: int) -> str:
    """`obs[i]` with the name of the part of the layout it belongs to, e.g. 'obs[12] (lidar)'."""
    for part in OBS_LAYOUT:
        lo, hi = part["slice"]
        if lo <= index < hi:
            return f"obs[{index}] ({part['name']})"
    return f"obs[{index}]"


def check_observation(obs, obs_size: int = 49) -> np.ndarray:
    """-> obs as float32 (n, obs_size), or ObservationError saying what is wrong with it."""
    try:
        array = np.asarray(obs)
    except Exception as error:  # ragged lists and objects numpy cannot hold as one array
        raise ObservationError(f"obs is not an array of numbers ({type(error).__name__}: {error})") from error
    if array.dtype.kind not in "fiu":
        raise ObservationError(f"obs has dtype {array.dtype}; expected numbers (float32 preferred)")
    if array.ndim == 1:
        array = array[None]
    if array.ndim != 2 or array.shape[1] != obs_size or array.shape[0] == 0:
        raise ObservationError(f"obs has shape {np.shape(obs)}; expected ({obs_size},) or (n, {obs_size}), n >= 1")
    with np.errstate(over="ignore"):
        wide = array.astype(np.float64)
        single = array.astype(np.float32)
    bad = ~np.isfinite(wide) | ~np.isfinite(single)  # a float64 beyond float32's range too
    if bad.any():
        row, col = np.argwhere(bad)[0]
        where = f"obs row {row}: " if array.shape[0] > 1 else ""
        value = float(wide[row, col])
        raise ObservationError(f"{where}{observation_entry(int(col))} is {value!r}; every entry must be finite")
    return single


def robot_session(source):
    """An onnxruntime session as the robot runs it: one thread (the ONNX runner and the compute
    measurement of experiments/paper use it too)."""
    try:
        import onnxruntime as ort
    except ImportError as error:
        raise PolicyFileError(f"onnxruntime is not installed ({error}): pip install -e '.[export]'") from error
    options = ort.SessionOptions()
    # one thread: the robot's CPU budget, and a latency that does not depend on the other users here
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.log_severity_level = 3
    try:
        return ort.InferenceSession(source, options, providers=["CPUExecutionProvider"])
    except Exception as error:  # onnxruntime's own (protobuf, graph) errors, whatever their class
        if isinstance(source, (bytes, bytearray)):
            raise PolicyFileError(f"the ONNX model is not readable ({type(error).__name__}: {error})") from error
        raise PolicyFileError(
            f"{source} is not a readable ONNX policy ({type(error).__name__}: {error}); export it again "
            "with `make export RUN=<run>`"
        ) from error


class OnnxPolicy:
    """An exported policy.onnx: act(obs) -> actions in robot units, after check_observation."""

    def __init__(self, path):
        self.path = path
        self.session = robot_session(str(path))
        self.obs_size = int(self.session.get_inputs()[0].shape[-1])
        # the action's timing, as the export recorded it: what a Controller for this policy needs
        props = self.session.get_modelmeta().custom_metadata_map
        try:
            self.d_min, self.d_max = float(props["d_min_s"]), float(props["d_max_s"])
            fixed = props["fixed_duration_s"]
        except (KeyError, ValueError) as error:
            raise PolicyFileError(f"{path} lacks the export's timing metadata ({error}): export it again") from error
        self.fixed_duration = None if fixed == "none" else float(fixed)
        # the arena it was trained on (exports from before maps were files: the paper's)
        self.map, self.map_sha256 = props.get("map", "paper"), props.get("map_sha256", "")
        self.trained_maps = json.loads(props.get("maps", "[]"))  # non-empty: trained over many arenas
        if json.loads(props.get("observation_layout", "null")) != json.loads(json.dumps(OBS_LAYOUT)):
            raise PolicyFileError(
                f"{path} was exported for another observation layout than the one this controller builds: "
                "export it again with this version"
            )

    def act(self, obs) -> np.ndarray:
        (action,) = self.session.run(["action"], {"obs": check_observation(obs, self.obs_size)})
        return action
