"""Geometry against analytic truths and kornia as an oracle."""
import math

import pytest
import torch
from kornia.geometry.depth import warp_frame_depth

from featrecon.geometry import (backproject, invert_pose, inverse_warp, pose_vec_to_mat, project,
                                scale_intrinsics, se3_exp, se3_log, so3_exp, so3_log, visible_in_source)


def kitti_K(h=40, w=120, dtype=torch.float64, batch=1):
    K = torch.tensor([[721.5377 * w / 1242, 0, 609.5593 * w / 1242],
                      [0, 721.5377 * h / 375, 172.854 * h / 375], [0, 0, 1]], dtype=dtype)
    return K.expand(batch, 3, 3).clone()


def random_pose(b, gen, dtype=torch.float64, rot=0.05, trans=0.3):
    vec = torch.cat([torch.randn(b, 3, generator=gen, dtype=dtype) * rot,
                     torch.randn(b, 3, generator=gen, dtype=dtype) * trans], 1)
    return se3_exp(vec)


def test_se3_exp_log_roundtrip(rng):
    vec = torch.cat([torch.randn(64, 3, generator=rng, dtype=torch.float64) * 0.6,
                     torch.randn(64, 3, generator=rng, dtype=torch.float64)], 1)
    vec[0, :3] = 0  # zero rotation
    vec[1, :3] = 1e-7  # tiny rotation (Taylor branch)
    vec = vec[vec[:, :3].norm(dim=1) < 3.0]  # the log is unique for angles below pi
    T = se3_exp(vec)
    R = T[:, :3, :3]
    n = len(vec)
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(n, 3, 3), atol=1e-12)
    assert n > 50
    assert torch.allclose(torch.det(R), torch.ones(n, dtype=torch.float64))
    assert torch.allclose(se3_log(T), vec, atol=1e-9)


def test_se3_exp_matches_matrix_exponential(rng):
    vec = torch.randn(8, 6, generator=rng, dtype=torch.float64)
    W = torch.zeros(8, 4, 4, dtype=torch.float64)
    u, v = vec[:, :3], vec[:, 3:]
    W[:, 0, 1], W[:, 0, 2], W[:, 1, 2] = -u[:, 2], u[:, 1], -u[:, 0]
    W[:, 1, 0], W[:, 2, 0], W[:, 2, 1] = u[:, 2], -u[:, 1], u[:, 0]
    W[:, :3, 3] = v
    assert torch.allclose(se3_exp(vec), torch.linalg.matrix_exp(W), atol=1e-10)


def test_so3_log_near_pi():
    axis = torch.tensor([[0.6, 0.0, 0.8]], dtype=torch.float64)
    for theta in (math.pi - 1e-5, math.pi - 1e-2):
        u = axis * theta
        assert torch.allclose(so3_log(so3_exp(u)), u, atol=1e-6)


def test_pose_conventions_share_rotation(rng):
    vec = torch.randn(4, 6, generator=rng, dtype=torch.float64) * 0.3
    Ts = [pose_vec_to_mat(vec, c) for c in ("se3", "caffe", "rt")]
    for T in Ts[1:]:
        assert torch.allclose(T[:, :3, :3], Ts[0][:, :3, :3])
    assert torch.allclose(Ts[1][:, :3, 3:], Ts[1][:, :3, :3] @ vec[:, 3:, None])
    assert torch.allclose(Ts[2][:, :3, 3], vec[:, 3:])


def test_invert_pose(rng):
    T = random_pose(5, rng, rot=1.0)
    assert torch.allclose(invert_pose(T) @ T, torch.eye(4, dtype=torch.float64).expand(5, 4, 4), atol=1e-12)


def test_scale_intrinsics():
    K = kitti_K(375, 1242)
    Ks = scale_intrinsics(K, 608 / 1242, 160 / 375)
    assert torch.allclose(Ks[0, 0, 0], K[0, 0, 0] * 608 / 1242)
    assert torch.allclose(Ks[0, 0, 2], K[0, 0, 2] * 608 / 1242)
    assert torch.allclose(Ks[0, 1, 1], K[0, 1, 1] * 160 / 375)
    assert torch.allclose(Ks[0, 1, 2], K[0, 1, 2] * 160 / 375)
    assert Ks[0, 2, 2] == 1


def test_backproject_project_roundtrip(rng):
    K = kitti_K(batch=2)
    depth = 1 + 20 * torch.rand(2, 1, 40, 120, generator=rng, dtype=torch.float64)
    pts = backproject(depth, torch.linalg.inv(K))
    assert torch.allclose(pts[:, 2:3], depth)
    pix, z = project(pts, K)
    v, u = torch.meshgrid(torch.arange(40, dtype=torch.float64), torch.arange(120, dtype=torch.float64),
                          indexing="ij")
    assert torch.allclose(pix[:, 0], u.expand(2, 40, 120), atol=1e-9)
    assert torch.allclose(pix[:, 1], v.expand(2, 40, 120), atol=1e-9)


def test_identity_pose_returns_source(rng):
    src = torch.rand(2, 5, 40, 120, generator=rng, dtype=torch.float64)
    depth = 1 + 10 * torch.rand(2, 1, 40, 120, generator=rng, dtype=torch.float64)
    warped, valid = inverse_warp(src, depth, torch.eye(4, dtype=torch.float64).expand(2, 4, 4), kitti_K(batch=2))
    assert valid.all()
    assert torch.allclose(warped, src, atol=1e-9)


def test_stereo_shift_is_f_b_over_z():
    """Pure x-translation with constant depth shifts by exactly f*b/Z pixels."""
    h, w = 20, 64
    K = kitti_K(h, w)
    f, b, Z = K[0, 0, 0].item(), 0.54, 9.0
    shift = f * b / Z  # pixels
    # source = right image with a linear ramp in x: value = column index
    cols = torch.arange(w, dtype=torch.float64).expand(1, 1, h, w).clone()
    T = torch.eye(4, dtype=torch.float64)[None].clone()
    T[0, 0, 3] = -b  # left -> right camera: X_R = X_L - b
    warped, valid = inverse_warp(cols, torch.full((1, 1, h, w), Z, dtype=torch.float64), T, K)
    expected = torch.arange(w, dtype=torch.float64) - shift
    assert torch.allclose(warped[0, 0][valid[0, 0]], expected.expand(h, w)[valid[0, 0]], atol=1e-9)
    # validity: exactly the columns whose projection stays inside [0, w-1]
    assert torch.equal(valid[0, 0, 0], expected >= 0)


@pytest.mark.parametrize("C", [3, 32])
def test_inverse_warp_matches_kornia(C, rng):
    B, h, w = 2, 32, 96
    src = torch.rand(B, C, h, w, generator=rng)
    depth = 2 + 30 * torch.rand(B, 1, h, w, generator=rng)
    T = random_pose(B, rng, dtype=torch.float32)
    K = kitti_K(h, w, torch.float32, B)
    ours, valid = inverse_warp(src, depth, T, K)
    ref = warp_frame_depth(src, depth, T, K)
    assert valid.float().mean() > 0.5
    m = valid.expand_as(ours)
    assert (ours[m] - ref[m]).abs().max() < 1e-4


def test_inverse_warp_different_source_intrinsics_and_size(rng):
    """K_src differs (other principal point, other resolution): compare with explicit projection."""
    h, w = 24, 80
    K_ref = kitti_K(h, w)
    K_src = scale_intrinsics(kitti_K(h, w), 0.5, 0.5)
    K_src[:, 0, 2] += 1.5
    src = torch.rand(1, 2, h // 2, w // 2, generator=rng, dtype=torch.float64)
    depth = 5 + torch.rand(1, 1, h, w, generator=rng, dtype=torch.float64)
    T = random_pose(1, rng, rot=0.01, trans=0.1)
    warped, valid = inverse_warp(src, depth, T, K_ref, K_src)
    pts = backproject(depth, torch.linalg.inv(K_ref))
    pts_src = (T[:, :3, :3] @ pts.reshape(1, 3, -1) + T[:, :3, 3:]).reshape(1, 3, h, w)
    pix, _ = project(pts_src, K_src)
    # bilinear sampling by hand at one valid pixel
    ys, xs = torch.nonzero(valid[0, 0], as_tuple=True)
    i = len(ys) // 2
    y, x = ys[i], xs[i]
    u, v = pix[0, 0, y, x], pix[0, 1, y, x]
    u0, v0 = int(u.floor()), int(v.floor())
    a, bb = u - u0, v - v0
    s = src[0, :, v0:v0 + 2, u0:u0 + 2]
    manual = (s[:, 0, 0] * (1 - a) * (1 - bb) + s[:, 0, 1] * a * (1 - bb)
              + s[:, 1, 0] * (1 - a) * bb + s[:, 1, 1] * a * bb)
    assert torch.allclose(warped[0, :, y, x], manual, atol=1e-9)


def test_points_behind_camera_are_invalid():
    K = kitti_K(10, 30)
    T = torch.eye(4, dtype=torch.float64)[None].clone()
    T[0, 2, 3] = -10.0  # move everything 10 m backwards: depth 5 ends at z = -5
    _, valid = inverse_warp(torch.rand(1, 1, 10, 30, dtype=torch.float64),
                            torch.full((1, 1, 10, 30), 5.0, dtype=torch.float64), T, K)
    assert not valid.any()


def test_gradcheck_warp_wrt_source_depth_pose(rng):
    h, w = 6, 9
    K = kitti_K(h, w)
    src = torch.rand(1, 2, h, w, generator=rng, dtype=torch.float64, requires_grad=True)
    depth = (3 + torch.rand(1, 1, h, w, generator=rng, dtype=torch.float64)).requires_grad_()
    vec = (torch.randn(1, 6, generator=rng, dtype=torch.float64) * 0.02).requires_grad_()

    def f(s, d, p):
        return inverse_warp(s, d, se3_exp(p), K)[0]

    assert torch.autograd.gradcheck(f, (src, depth, vec), eps=1e-6, atol=1e-5)


def test_inplace_no_grad_path_equals_autograd_path(rng):
    src = torch.rand(2, 4, 24, 70, generator=rng)
    depth = 2 + 30 * torch.rand(2, 1, 24, 70, generator=rng)
    T = random_pose(2, rng, dtype=torch.float32)
    K = kitti_K(24, 70, torch.float32, 2)
    with torch.no_grad():
        a, va = inverse_warp(src, depth, T, K)
    b, vb = inverse_warp(src, depth.clone().requires_grad_(), T, K)
    assert torch.equal(va, vb)
    assert torch.allclose(a, b.detach(), atol=1e-6)


def test_visible_in_source_marks_an_occluder_and_the_image_border():
    """Plane at 10 m seen by a camera shifted 0.5 m along x (f = 50 px: 2.5 px disparity); where
    the source instead sees something at 6 m the reference point is occluded."""
    h, w = 12, 40
    K = torch.tensor([[[50.0, 0, 19.5], [0, 50.0, 5.5], [0, 0, 1]]], dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)[None]
    T[0, 0, 3] = -0.5
    depth = torch.full((1, 1, h, w), 10.0, dtype=torch.float64)
    src_depth = depth.clone()
    src_depth[..., 20:30] = 6.0  # an occluder in the source's columns 20-29
    vis = visible_in_source(depth, src_depth, T, K)[0, 0]
    u_src = torch.arange(w, dtype=torch.float64) - 2.5  # where reference column u lands
    inside = (u_src >= 0) & (u_src <= w - 1)
    clear = (u_src < 19) | (u_src > 30)  # bilinear support entirely off the occluder
    assert bool(vis[:, inside & clear].all())
    assert not bool(vis[:, (u_src >= 20) & (u_src <= 29)].any())
    assert not bool(vis[:, ~inside].any())
