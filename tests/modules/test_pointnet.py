import pytest
import torch

from torchrl_dexgrasp.modules.pointnet import (
    AutoencoderConfig,
    PointCloudAutoencoder,
    chamfer_distance,
    load_encoder,
    save_encoder,
)


def _brute_chamfer(a, b):
    out = []
    for x, y in zip(a, b):
        ab = sum(min(((p - q) ** 2).sum() for q in y) for p in x) / len(x)
        ba = sum(min(((p - q) ** 2).sum() for p in x) for q in y) / len(y)
        out.append(ab + ba)
    return torch.stack(out)


def test_chamfer_matches_brute_force():
    gen = torch.Generator().manual_seed(0)
    a = torch.rand(3, 17, 3, generator=gen, dtype=torch.float64)
    b = torch.rand(3, 11, 3, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(chamfer_distance(a, b), _brute_chamfer(a, b))
    assert torch.allclose(chamfer_distance(a, a), torch.zeros(3, dtype=torch.float64))
    with pytest.raises(ValueError):
        chamfer_distance(torch.zeros(2, 4, 2), torch.zeros(2, 4, 2))


def test_autoencoder_shapes_and_gradients():
    ae = PointCloudAutoencoder(AutoencoderConfig(num_points=256))
    recon, latent = ae(torch.randn(4, 300, 3) * 0.05)
    assert recon.shape == (4, 256, 3) and latent.shape == (4, 64)
    chamfer_distance(recon, torch.randn(4, 300, 3)).mean().backward()
    assert all(p.grad is not None for p in ae.parameters())


def test_encoder_round_trip(tmp_path):
    ae = PointCloudAutoencoder()
    x = torch.randn(2, 1024, 3) * 0.05
    save_encoder(ae.encoder, tmp_path / "enc.pt", note="test")
    enc = load_encoder(tmp_path / "enc.pt")
    torch.testing.assert_close(enc(x), ae.encoder(x))
    assert not any(p.requires_grad for p in enc.parameters())
