"""Tactile fingertip arrays built from MJX contact data (paper Sec. 3.7).

The paper simulates "a tactile sensor array with 18 sensory elements on each
fingertip, where the pressure value at each sensor is approximated using a radial
basis function centered at the contact location multiplied by the contact force,
yielding values between 0 and 7". MuJoCo's touch sensors give one summed value per
site, so the array is built here from the contact list:

    z[t, e] = clip( scale * sum_c  [c on tip t and touching] * f_n(c)
                                  * exp(-|p_e - p_c|^2 / (2 sigma^2)),  0, max_value )

with p_e the element position and p_c the contact point, both in the frame of tip
geom t, and f_n(c) the contact's normal force in newtons.

Element layout (fixed, in each tip geom's frame): the elements sit on the sphere's
surface on the pad, the side that faces the block when the finger closes. With e_long
the finger's long axis (local -z, towards the tip), e_close the closing direction
(local -x for index and middle, +x for the mirrored thumb) and e_lat = local +y,

    u(b, g) = cos g (sin b e_close + cos b e_long) + sin g e_lat,   p = radius u(b, g)

on a 6 x 3 grid: 6 rows along the finger, b = 0.82 + 0.3 k (k = -2.5 .. 2.5, i.e.
0.07 .. 1.57 rad from the tip's apex) and 3 columns across it, g in {-0.35, 0, 0.35}
rad. Element e = 3 * row + column. Neighbouring elements are 3.0 mm (rows) and 3.4 mm
(columns) apart on a 10 mm tip.

Calibration (defaults of `TactileSettings`): sigma = 3 mm, about one element spacing,
so a point contact lights a 3 x 3 patch (neighbours at ~0.6 of the peak, diagonals at
~0.35); scale = 1.0 per newton. The contact point falls between elements, so a tip's
peak reads ~0.88 x its normal force: the recorded grips (grips.json) read peaks of 5.9
on the thumb (6.7 N) and 3.1 on index and middle (3.3 N each) in the three-finger grip,
and 3.6 / 3.4 (thumb / finger, ~4.4 N) in the two-finger grips; inside the paper's
0..7 range. An element saturates at 7 only above ~8 N on its tip (a hard squeeze, e.g.
both finger targets at the top of the action range).

All MuJoCo-internal (private) access lives in `contact_readout`; it is tested
against C MuJoCo's `mj_contactForce` so that an upgrade that moves the fields fails
loudly.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

N_ELEMENTS = 18
N_ROWS = 6
N_COLUMNS = 3


@dataclasses.dataclass(frozen=True)
class TactileSettings:
    """Tactile model constants.

    Attributes:
      sigma: RBF width in metres (> 0, at most 0.02).
      scale: value per newton of normal force at an element under the contact (> 0).
      max_value: upper clip of each element (> 0; the paper's arrays read 0..7).
      row_centre: polar angle (rad, from the tip's apex) of the grid's centre.
      row_spacing: polar spacing of the 6 rows (rad).
      column_spacing: azimuthal spacing of the 3 columns (rad).
    """

    sigma: float = 0.003
    scale: float = 1.0
    max_value: float = 7.0
    row_centre: float = 0.82
    row_spacing: float = 0.3
    column_spacing: float = 0.35

    def __post_init__(self):
        _check_range("sigma", self.sigma, 0.0, 0.02, low_open=True)
        _check_range("scale", self.scale, 0.0, 1e3, low_open=True)
        _check_range("max_value", self.max_value, 0.0, 1e3, low_open=True)
        _check_range("row_centre", self.row_centre, 0.0, math.pi)
        _check_range("row_spacing", self.row_spacing, 0.0, 0.6, low_open=True)
        _check_range("column_spacing", self.column_spacing, 0.0, 0.6, low_open=True)
        half = 0.5 * (N_ROWS - 1) * self.row_spacing
        if self.row_centre - half < 0.0 or self.row_centre + half > math.pi:
            raise ValueError(
                "row_centre +- 2.5 * row_spacing must stay in [0, pi] rad "
                f"(the sphere's polar range); got row_centre={self.row_centre}, "
                f"row_spacing={self.row_spacing}"
            )


def _check_range(name, value, low, high, low_open=False):
    ok = math.isfinite(value) and (value > low if low_open else value >= low) and value <= high
    if not ok:
        bracket = "(" if low_open else "["
        raise ValueError(f"{name} must be in {bracket}{low}, {high}]; got {value!r}")


def element_positions(radius: float, closing_sign: float, settings: TactileSettings) -> np.ndarray:
    """Element positions on one spherical tip, in the tip geom's frame.

    Args:
      radius: tip sphere radius (m).
      closing_sign: -1 for fingers that close along local -x (index, middle),
        +1 for the mirrored thumb.
      settings: grid angles.

    Returns:
      (18, 3) float array, row-major over the (6 rows, 3 columns) grid.
    """
    ks = np.arange(N_ROWS) - 0.5 * (N_ROWS - 1)
    b = settings.row_centre + settings.row_spacing * ks
    g = settings.column_spacing * (np.arange(N_COLUMNS) - 0.5 * (N_COLUMNS - 1))
    bb, gg = np.meshgrid(b, g, indexing="ij")  # (6, 3)
    e_close = np.array([closing_sign, 0.0, 0.0])
    e_long = np.array([0.0, 0.0, -1.0])
    e_lat = np.array([0.0, 1.0, 0.0])
    u = (np.cos(gg)[..., None] * (np.sin(bb)[..., None] * e_close + np.cos(bb)[..., None] * e_long)
         + np.sin(gg)[..., None] * e_lat)
    return (radius * u).reshape(N_ELEMENTS, 3)


class ContactReadout(NamedTuple):
    """Per contact slot (ncon static), as read from MJX.

    pos: (ncon, 3) contact point in world coordinates (midpoint between the geoms).
    normal: (ncon, 3) contact normal in world coordinates (geom1 -> geom2).
    dist: (ncon,) signed distance; < 0 means penetrating (touching).
    geom: (ncon, 2) int geom ids.
    normal_force: (ncon,) normal force (N, >= 0); zero for inactive slots.
    """

    pos: jax.Array
    normal: jax.Array
    dist: jax.Array
    geom: jax.Array
    normal_force: jax.Array


def contact_readout(m: mjx.Model, d: mjx.Data) -> ContactReadout:
    """Reads the contact list and each contact's normal force from MJX data.

    This is the ONLY place that touches MJX's private layout (mujoco-mjx 3.17):
    `d._impl.contact` (pos, frame, dist, geom, dim, efc_address) and
    `mujoco.mjx._src.support.contact_force_dim`. The data must come from
    `mjx.forward` or `mjx.step` (efc_force filled in).

    Args:
      m: mjx model.
      d: mjx data (unbatched; vmap for batches).

    Returns:
      ContactReadout with arrays over the static contact slots.
    """
    from mujoco.mjx._src import support  # private path, kept here on purpose

    c = d._impl.contact
    ncon = int(np.asarray(c.dim).shape[0])
    normal_force = jnp.zeros((ncon,), dtype=c.dist.dtype)
    for dim in np.unique(np.asarray(c.dim)):
        force, idx = support.contact_force_dim(m, d, int(dim))
        if len(idx):
            normal_force = normal_force.at[np.asarray(idx)].set(force[:, 0])
    return ContactReadout(
        pos=c.pos,
        normal=c.frame[:, 0],
        dist=c.dist,
        geom=c.geom,
        normal_force=normal_force,
    )


def tip_contact_mask(readout: ContactReadout, tip_geoms: jax.Array) -> jax.Array:
    """Which touching contact slot belongs to which tip.

    Args:
      readout: contact readout (ncon slots).
      tip_geoms: (n_tips,) int geom ids of the tips.

    Returns:
      (n_tips, ncon) bool: slot c involves tip t and has dist < 0.
    """
    on_tip = (readout.geom[None, :, 0] == tip_geoms[:, None]) | (
        readout.geom[None, :, 1] == tip_geoms[:, None]
    )
    return on_tip & (readout.dist[None, :] < 0.0)


def tactile_values(
    tip_pos: jax.Array,
    tip_mat: jax.Array,
    elements: jax.Array,
    contact_pos: jax.Array,
    contact_force: jax.Array,
    mask: jax.Array,
    settings: TactileSettings,
) -> jax.Array:
    """The tactile arrays (pure geometry, no MuJoCo access).

    Args:
      tip_pos: (n_tips, 3) tip geom centres, world frame.
      tip_mat: (n_tips, 3, 3) tip geom orientations (columns = local axes in world).
      elements: (n_tips, 18, 3) element positions in each tip's frame.
      contact_pos: (ncon, 3) contact points, world frame.
      contact_force: (ncon,) normal forces (N).
      mask: (n_tips, ncon) which slot acts on which tip (and is touching).
      settings: sigma, scale, max_value.

    Returns:
      (n_tips, 18) values in [0, max_value].
    """
    rel = contact_pos[None, :, :] - tip_pos[:, None, :]  # (T, C, 3)
    local = jnp.einsum("tji,tcj->tci", tip_mat, rel)  # R^T (p - x)
    d2 = jnp.sum((local[:, :, None, :] - elements[:, None, :, :]) ** 2, axis=-1)  # (T, C, E)
    rbf = jnp.exp(-d2 / (2.0 * settings.sigma**2))
    weight = jnp.where(mask, contact_force[None, :], 0.0)  # (T, C)
    raw = settings.scale * jnp.einsum("tc,tce->te", weight, rbf)
    return jnp.clip(raw, 0.0, settings.max_value)


class TipSensing(NamedTuple):
    """What the fingertips sense in one state.

    tactile: (n_tips, 18) tactile arrays in [0, max_value].
    contact: (n_tips,) bool, tip touches the block (some slot with dist < 0).
    normal_force: (n_tips,) summed normal force on each tip (N).
    """

    tactile: jax.Array
    contact: jax.Array
    normal_force: jax.Array


def sense(
    m: mjx.Model,
    d: mjx.Data,
    tip_geoms: jax.Array,
    elements: jax.Array,
    settings: TactileSettings,
) -> TipSensing:
    """Tactile arrays, contact flags and normal forces of all tips.

    Args:
      m, d: mjx model and (forwarded) data, unbatched.
      tip_geoms: (n_tips,) tip geom ids.
      elements: (n_tips, 18, 3) element positions in the tip frames.
      settings: tactile constants.
    """
    readout = contact_readout(m, d)
    mask = tip_contact_mask(readout, tip_geoms)
    tactile = tactile_values(
        d.geom_xpos[tip_geoms],
        d.geom_xmat[tip_geoms],
        elements,
        readout.pos,
        readout.normal_force,
        mask,
        settings,
    )
    force = jnp.sum(jnp.where(mask, readout.normal_force[None, :], 0.0), axis=1)
    return TipSensing(tactile=tactile, contact=jnp.any(mask, axis=1), normal_force=force)
