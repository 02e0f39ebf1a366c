import newton
import pytest
import torch
import warp as wp


def box_variant(
    hx: float, hy: float, hz: float, *, density: float = 50.0, mu: float = 0.5
) -> newton.ModelBuilder:
    """A one-body builder of a box standing on z = 0 (object-frame convention), half extents [m]."""
    b = newton.ModelBuilder()
    body = b.add_body(label="box")
    b.add_shape_box(
        body,
        xform=wp.transform((0.0, 0.0, hz), wp.quat_identity()),
        hx=hx,
        hy=hy,
        hz=hz,
        cfg=newton.ModelBuilder.ShapeConfig(density=density, mu=mu),
    )
    return b


def frame(approach, finger) -> torch.Tensor:
    """Gripper rotation [3, 3] with columns approach, finger, approach x finger."""
    a = torch.nn.functional.normalize(torch.tensor(approach, dtype=torch.float32), dim=0)
    f = torch.tensor(finger, dtype=torch.float32)
    f = torch.nn.functional.normalize(f - (f @ a) * a, dim=0)
    return torch.stack([a, f, torch.linalg.cross(a, f)], dim=1)


@pytest.fixture(scope="session")
def box_engine():
    """A pushing engine over one 0.4 x 0.8 x 0.4 m, 6.4 kg box, two trials (six worlds), under the
    ``realistic`` physics profile (a 1x hand: the contact points below are placed for it)."""
    from dualwarp.sim.engine import TrialEngine
    from dualwarp.tasks import get_task

    return TrialEngine([box_variant(0.2, 0.4, 0.2)], task="pushing", trial_count=2, device="cpu",
                       config=get_task("pushing").protocol(physics="realistic"))
