"""Pure, differentiable camera geometry. Batch-size agnostic, any float dtype/device.

Conventions (stated once, used everywhere):

* Pixel coordinates: integer pixel centres. Pixel ``(u, v)`` is column ``u`` and row
  ``v`` of the tensor, ``u`` in ``[0, W-1]``, ``v`` in ``[0, H-1]``. Sampling uses
  ``grid_sample(..., align_corners=True)`` so normalised ``-1``/``+1`` are the centres
  of the first/last pixel. Outside the image samples are zero.
* ``K`` is 3x3 in the pixel units of the tensor it is used with. A feature map at
  stride ``s`` uses ``scale_intrinsics(K, 1/s, 1/s)``.
* ``T_a_to_b`` (4x4) maps homogeneous points from camera ``a``'s frame to camera
  ``b``'s frame: ``X_b = T_a_to_b @ X_a``. Cameras look along +z, x right, y down.
* Depth is camera z (metres), shape ``(B, 1, H, W)``.
* A 6-vector pose ``[u, v]`` is axis-angle ``u`` (radians) then translation part
  ``v``; see :func:`pose_vec_to_mat` for the conventions offered.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = [
    "hat",
    "se3_exp",
    "se3_log",
    "so3_exp",
    "so3_log",
    "pose_vec_to_mat",
    "invert_pose",
    "scale_intrinsics",
    "pixel_grid",
    "backproject",
    "project",
    "sampling_grid",
    "inverse_warp",
    "visible_in_source",
]

_SMALL = 1e-4  # below this rotation angle (rad) Taylor series are used


def hat(w: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric matrix of ``w``: (..., 3) -> (..., 3, 3), ``hat(a) @ b = a x b``."""
    x, y, z = w.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(w.shape[:-1] + (3, 3))


def _vee(m: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`hat` for the antisymmetric part: (..., 3, 3) -> (..., 3)."""
    return torch.stack([m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1) * 0.5


def _rodrigues_coeffs(theta2: torch.Tensor):
    """Coefficients A=sin t/t, B=(1-cos t)/t^2, C=(t-sin t)/t^3, safe at t=0 (also in grad)."""
    small = theta2 < _SMALL**2
    t2 = torch.where(small, torch.ones_like(theta2), theta2)
    t = t2.sqrt()
    a = torch.where(small, 1 - theta2 / 6 + theta2**2 / 120, torch.sin(t) / t)
    b = torch.where(small, 0.5 - theta2 / 24 + theta2**2 / 720, (1 - torch.cos(t)) / t2)
    c = torch.where(small, 1.0 / 6 - theta2 / 120 + theta2**2 / 5040, (t - torch.sin(t)) / (t2 * t))
    return a, b, c


def so3_exp(u: torch.Tensor) -> torch.Tensor:
    """Rotation matrix from axis-angle: (..., 3) -> (..., 3, 3) (Rodrigues)."""
    a, b, _ = _rodrigues_coeffs((u * u).sum(-1))
    W = hat(u)
    eye = torch.eye(3, dtype=u.dtype, device=u.device).expand(W.shape)
    return eye + a[..., None, None] * W + b[..., None, None] * (W @ W)


def se3_exp(vec: torch.Tensor) -> torch.Tensor:
    """Exponential map of se(3): (B, 6) ``[u, v]`` -> (B, 4, 4).

    ``R = exp(hat(u))`` and ``t = V(u) v`` with ``V = I + B hat(u) + C hat(u)^2``: the
    group exponential, so :func:`se3_log` inverts it exactly.
    """
    u, v = vec[..., :3], vec[..., 3:]
    a, b, c = _rodrigues_coeffs((u * u).sum(-1))
    W = hat(u)
    W2 = W @ W
    eye = torch.eye(3, dtype=vec.dtype, device=vec.device).expand(W.shape)
    R = eye + a[..., None, None] * W + b[..., None, None] * W2
    V = eye + b[..., None, None] * W + c[..., None, None] * W2
    t = (V @ v[..., None])
    return _assemble(R, t)


def _assemble(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """(…,3,3), (…,3,1) -> (…,4,4) homogeneous transform."""
    bottom = torch.zeros(R.shape[:-2] + (1, 4), dtype=R.dtype, device=R.device)
    bottom[..., 0, 3] = 1
    return torch.cat([torch.cat([R, t], -1), bottom], -2)


def so3_log(R: torch.Tensor) -> torch.Tensor:
    """Axis-angle from a rotation matrix: (..., 3, 3) -> (..., 3), angle in [0, pi]."""
    cos = ((R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1.0, 1.0)
    theta = torch.acos(cos)
    w = _vee(R)  # = sin(theta) * axis
    sin = torch.sin(theta)
    small = theta < 1e-3
    near_pi = theta > torch.pi - 1e-3
    regular = ~(small | near_pi)
    scale = torch.where(regular, theta / torch.where(regular, sin, torch.ones_like(sin)), 1 + theta**2 / 6)
    out = w * scale[..., None]
    if near_pi.any():
        # sin ~ 0: recover the axis n from the symmetric part S = (1 - cos) n n^T.
        S = (R + R.transpose(-1, -2)) / 2 - cos[..., None, None] * torch.eye(3, dtype=R.dtype, device=R.device)
        diag = S.diagonal(dim1=-2, dim2=-1)
        k = diag.argmax(-1)
        col = torch.gather(S, -1, k[..., None, None].expand(S.shape[:-1] + (1,))).squeeze(-1)
        skk = torch.gather(diag, -1, k[..., None])
        n = col / (skk * (1 - cos[..., None])).clamp_min(1e-24).sqrt()
        sign = torch.where((n * w).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(R.dtype)
        out = torch.where(near_pi[..., None], n * sign * theta[..., None], out)
    return out


def se3_log(T: torch.Tensor) -> torch.Tensor:
    """Logarithm of SE(3): (B, 4, 4) -> (B, 6) ``[u, v]``, inverse of :func:`se3_exp`."""
    R, t = T[..., :3, :3], T[..., :3, 3:]
    u = so3_log(R)
    theta2 = (u * u).sum(-1)
    a, b, _ = _rodrigues_coeffs(theta2)
    small = theta2 < 1e-6
    safe = torch.where(small, torch.ones_like(theta2), theta2)
    coef = torch.where(small, 1.0 / 12 + theta2 / 720, (1 - a / (2 * b)) / safe)
    W = hat(u)
    eye = torch.eye(3, dtype=T.dtype, device=T.device).expand(W.shape)
    V_inv = eye - 0.5 * W + coef[..., None, None] * (W @ W)
    v = (V_inv @ t).squeeze(-1)
    return torch.cat([u, v], -1)


def pose_vec_to_mat(vec: torch.Tensor, convention: str = "se3") -> torch.Tensor:
    """6-vector ``[u, v]`` -> (B, 4, 4) transform.

    ``convention``:
      * ``"se3"`` (default, the paper's se(3) vector): the group exponential :func:`se3_exp`.
      * ``"caffe"`` (released code): ``T = [R(u) | R(u) v]``.
      * ``"rt"``: ``T = [R(u) | v]`` (translation used as is).
    """
    if convention == "se3":
        return se3_exp(vec)
    R = so3_exp(vec[..., :3])
    v = vec[..., 3:, None]
    if convention == "caffe":
        return _assemble(R, R @ v)
    if convention == "rt":
        return _assemble(R, v)
    raise ValueError(f"pose convention must be 'se3', 'caffe' or 'rt', got {convention!r}")


def invert_pose(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid transforms (..., 4, 4) using R^T (no general matrix inverse)."""
    Rt = T[..., :3, :3].transpose(-1, -2)
    return _assemble(Rt, -Rt @ T[..., :3, 3:])


def scale_intrinsics(K: torch.Tensor, sx: float, sy: float) -> torch.Tensor:
    """Intrinsics for an image resized by (sx, sy): fx, cx scale by sx; fy, cy by sy.

    (..., 3, 3) -> (..., 3, 3). This is the KITTI-tools rule (``cx' = sx * cx``); it
    ignores the sub-pixel shift ``0.5 * (sx - 1)`` of pixel-centre resampling, exactly
    as the reference implementations do.
    """
    S = torch.tensor([[sx, 0.0, 0.0], [0.0, sy, 0.0], [0.0, 0.0, 1.0]], dtype=K.dtype, device=K.device)
    return S @ K


def pixel_grid(h: int, w: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """Homogeneous pixel centres (3, h*w): rows are u (column), v (row), 1; row-major."""
    v, u = torch.meshgrid(
        torch.arange(h, dtype=dtype, device=device), torch.arange(w, dtype=dtype, device=device), indexing="ij"
    )
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(h * w, dtype=dtype, device=device)], 0)


def backproject(depth: torch.Tensor, K_inv: torch.Tensor) -> torch.Tensor:
    """Camera-frame points of every pixel: depth (B,1,H,W), K_inv (B,3,3) -> (B,3,H,W).

    ``X = depth * K_inv @ [u, v, 1]^T`` (z of the result equals depth).
    """
    B, _, H, W = depth.shape
    rays = K_inv @ pixel_grid(H, W, depth.dtype, depth.device)  # (B,3,HW)
    return (rays * depth.reshape(B, 1, H * W)).reshape(B, 3, H, W)


def project(points: torch.Tensor, K: torch.Tensor, eps: float = 1e-6):
    """Pixel coordinates of camera-frame points: (B,3,H,W), K (B,3,3) -> (pix (B,2,H,W), z (B,1,H,W)).

    ``pix = (K X)[:2] / z`` with z clamped below at ``eps`` (callers mask ``z <= eps``).
    """
    B, _, H, W = points.shape
    p = K @ points.reshape(B, 3, H * W)
    z = p[:, 2:3]
    pix = p[:, :2] / z.clamp_min(eps)
    return pix.reshape(B, 2, H, W), z.reshape(B, 1, H, W)


def sampling_grid(
    depth: torch.Tensor,
    T_ref_to_src: torch.Tensor,
    K_ref: torch.Tensor,
    K_src: torch.Tensor | None = None,
    src_size: tuple[int, int] | None = None,
    eps: float = 1e-6,
):
    """Where each reference pixel lands in the source image, as ``F.grid_sample`` wants it.

    Args:
        depth: (B, 1, h, w) z-depth of the reference view (metres).
        T_ref_to_src: (B, 4, 4) maps reference-camera points into the source camera.
        K_ref: (B, 3, 3) reference intrinsics at (h, w).
        K_src: (B, 3, 3) source intrinsics; defaults to ``K_ref``.
        src_size: source image (hs, ws); defaults to (h, w).

    Returns:
        ``(grid (B, h, w, 2), valid (B, 1, h, w) bool)``: grid = source pixel coordinates
        normalised for ``align_corners=True`` (-1 / +1 = first / last pixel centre), a
        permuted view of a (B, 2, h, w) tensor; ``valid`` as in :func:`inverse_warp`.

    Cost: the whole geometry is folded into one 3x3 matrix and a translation per batch
    item (``M = N K_src R K_ref^-1``, ``N`` = pixel -> normalised coordinates); the pixel
    grid enters by broadcasting (no pixel-grid tensor is built), so per pixel only one
    multiply-add, one division and the validity test remain.
    """
    if K_src is None:
        K_src = K_ref
    h, w = depth.shape[-2:]
    hs, ws = (h, w) if src_size is None else src_size
    dt, dev = depth.dtype, depth.device
    T = T_ref_to_src.to(dt)
    N = torch.tensor(
        [[2.0 / max(ws - 1, 1), 0.0, -1.0], [0.0, 2.0 / max(hs - 1, 1), -1.0], [0.0, 0.0, 1.0]], dtype=dt, device=dev,
    )
    NK = N @ K_src.to(dt)
    M = NK @ T[:, :3, :3] @ torch.linalg.inv(K_ref.to(dt))  # (B,3,3)
    t = (NK @ T[:, :3, 3:])[..., None]  # (B,3,1,1)
    u = torch.arange(w, dtype=dt, device=dev).view(1, 1, 1, w)
    v = torch.arange(h, dtype=dt, device=dev).view(1, 1, h, 1)
    rays = (M[:, :, 1, None, None] * v + M[:, :, 2, None, None]) + M[:, :, 0, None, None] * u  # (B,3,h,w)
    # addcmul: one pass; "rays * depth + t" broadcasts depth over 3 channels ~10x slower on the CPU
    p = torch.addcmul(t, rays, depth)
    z = p[:, 2:3]
    xy = p[:, :2] / z.clamp_min(eps)
    lim = 1 + 1e-5  # normalised units: absorbs rounding at the first/last pixel centre
    valid = (xy.abs().amax(1, keepdim=True) <= lim).logical_and_(z > eps)  # ~0.2 ms less than max of two views
    return xy.permute(0, 2, 3, 1), valid


def inverse_warp(
    source: torch.Tensor,
    depth: torch.Tensor,
    T_ref_to_src: torch.Tensor,
    K_ref: torch.Tensor,
    K_src: torch.Tensor | None = None,
    eps: float = 1e-6,
    fill: torch.Tensor | None = None,
):
    """Synthesise the reference view by sampling ``source`` (spatial-transformer warping).

    Args:
        source: (B, C, hs, ws) live view or its features, any C.
        depth: (B, 1, h, w) z-depth of the reference view (metres).
        T_ref_to_src: (B, 4, 4) maps reference-camera points into the source camera.
        K_ref: (B, 3, 3) reference intrinsics at (h, w).
        K_src: (B, 3, 3) source intrinsics at (hs, ws); defaults to ``K_ref``.
        fill: what a bilinear tap outside the source samples, broadcastable to (B, C, 1, 1);
            None = 0. Computed as ``sample(source - fill) + fill``: exactly the released
            code's warping of mean-subtracted images (with ``fill`` = the mean), border
            pixels blending the fill with the image as the bilinear weights say.

    Returns:
        ``(warped (B, C, h, w), valid (B, 1, h, w) bool)``; ``valid`` marks reference
        pixels whose 3-D point has positive depth in the source camera and projects
        inside the source image (between the first and last pixel centres).

    The grid comes from :func:`sampling_grid`; the bilinear sampling runs on the CPU in
    channels_last memory format from 8 channels up, whose kernel is faster.
    """
    grid, valid = sampling_grid(depth, T_ref_to_src, K_ref, K_src, source.shape[-2:], eps)
    if source.device.type == "cpu" and source.shape[1] >= 8:
        # the CPU bilinear kernel vectorises over channels in channels_last: ~2x faster at
        # C=32, still faster after paying the conversion; at C=3 the conversion eats the gain
        source = source.contiguous(memory_format=torch.channels_last)
    if fill is not None:
        fill = torch.as_tensor(fill, dtype=source.dtype, device=source.device)
        source = source - fill
    warped = F.grid_sample(source, grid.to(source.dtype), mode="bilinear", padding_mode="zeros", align_corners=True)
    if fill is not None:
        warped = warped + fill
    return warped, valid


def visible_in_source(
    depth: torch.Tensor,
    src_depth: torch.Tensor,
    T_ref_to_src: torch.Tensor,
    K_ref: torch.Tensor,
    K_src: torch.Tensor | None = None,
    rtol: float = 0.02,
) -> torch.Tensor:
    """Reference pixels that have a correspondence in the source view: (B, 1, h, w) bool.

    True where the pixel is ``valid`` for :func:`inverse_warp` and its 3-D point is the
    surface the source camera sees there, i.e. the source's z-depth ``src_depth``
    (B, 1, hs, ws), sampled bilinearly at the projection, agrees with the point's z in the
    source camera within ``rtol``; False for occluded (and out-of-view) pixels.
    """
    if K_src is None:
        K_src = K_ref
    z_src, valid = inverse_warp(src_depth, depth, T_ref_to_src, K_ref, K_src)
    B, _, h, w = depth.shape
    T = T_ref_to_src.to(depth.dtype)
    X = backproject(depth, torch.linalg.inv(K_ref.to(depth.dtype))).reshape(B, 3, -1)
    z = (T[:, 2:3, :3] @ X + T[:, 2:3, 3:]).reshape(B, 1, h, w)  # the point's z in the source camera
    return valid & ((z_src - z).abs() < rtol * z)
