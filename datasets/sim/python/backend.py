"""The backend interface the environment server drives: Meta-World (metaworld_backend.py)
and LIBERO (libero_backend.py, `--backend libero`) implement the same methods, with no
change to the protocol."""


class BackendError(Exception):
    """A request the backend cannot serve; reported to the client as an error reply."""

    def __init__(self, kind, message):
        super().__init__(message)
        self.kind = kind


class Backend:
    """A simulator family with named tasks."""

    name = "abstract"

    def describe(self):
        """Dict with backend_version, tasks [{name, instruction, index}], state_dim,
        action_dim, max_steps, fps, available_cameras."""
        raise NotImplementedError

    def configure(self, cameras, image_size):
        """Select the cameras (list of names, maybe empty) and the image size [h, w]."""
        raise NotImplementedError

    def reset(self, task, seed=None, config=None):
        """Start an episode; returns (state list[float], images {cam: uint8 HxWx3}, config dict).
        The same config reproduces the same episode."""
        raise NotImplementedError

    def step(self, action):
        """Apply one action; returns (state, images, reward, success, done)."""
        raise NotImplementedError

    def expert_action(self):
        """The scripted expert's action for the current state (BackendError if none)."""
        raise BackendError("unsupported", f"backend {self.name} has no scripted expert")

    def close(self):
        """Release simulator resources."""
