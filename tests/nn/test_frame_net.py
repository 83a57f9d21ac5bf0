import torch

from ud2e.nn.frame_net import FrameNetConfig, FrameNets, normalise_points

SMALL = FrameNetConfig(point_widths=(16, 32), head=32)


def test_normalise_points_removes_position_and_scale():
    points = torch.randn(2, 100, 3)
    out = normalise_points(points)
    assert torch.allclose(out, normalise_points(3.0 * points + torch.tensor([1.0, -2.0, 5.0])), atol=1e-5)
    assert torch.allclose(out.mean(dim=1), torch.zeros(2, 3), atol=1e-6)
    assert torch.allclose(out.square().sum(dim=2).mean(dim=1), torch.ones(2), atol=1e-5)


def test_the_networks_ignore_point_order_position_and_scale():
    torch.manual_seed(0)
    nets = FrameNets(SMALL).eval()
    points = torch.randn(3, 64, 3)
    moved = 2.5 * points[:, torch.randperm(64)] + torch.tensor([0.3, 0.1, -4.0])
    assert torch.allclose(nets.classify(points), nets.classify(moved), atol=1e-4)
    assert nets.classify(points).shape == (3, 24)


def test_an_untrained_correction_is_the_identity_and_is_always_a_rotation():
    torch.manual_seed(1)
    nets = FrameNets(SMALL)
    assert torch.allclose(nets.correct(torch.randn(4, 32, 3)), torch.eye(3).expand(4, 3, 3), atol=1e-6)
    for p in nets.fine.head[-1].parameters():
        torch.nn.init.normal_(p)
    rots = nets.correct(torch.randn(4, 32, 3))
    assert torch.allclose(rots @ rots.transpose(1, 2), torch.eye(3).expand(4, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(rots), torch.ones(4), atol=1e-5)


def test_config_round_trips():
    assert FrameNetConfig.from_dict(SMALL.to_dict()) == SMALL
