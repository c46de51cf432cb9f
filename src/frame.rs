//! Local shading frames.
//!
//! A [`Frame`] is a right-handed orthonormal basis `(x, y, z)` whose `z` axis is the shading
//! normal. Sample sets are fixed in the local frame (z-up); a frame carries them to world space
//! at each shading point with [`Frame::to_world`], and world directions back with
//! [`Frame::to_local`].

use glam::DVec3;

use crate::{Error, Result};

/// A right-handed orthonormal frame: `tangent × bitangent = normal`.
///
/// Local coordinates are `(w·x, w·y, w·z)`; the local `z` axis is the normal. The default frame
/// is the identity (world = local, z-up).
///
/// # Example
///
/// ```
/// use adaptive_bmc::frame::Frame;
/// use glam::DVec3;
///
/// # fn main() -> adaptive_bmc::Result<()> {
/// let n = DVec3::new(1.0, 2.0, 2.0) / 3.0;
/// let frame = Frame::from_normal(n)?;
/// // The local pole is the normal; round trips are exact up to rounding.
/// assert!((frame.to_world(DVec3::Z) - n).length() < 1e-15);
/// let w = DVec3::new(0.0, 0.6, 0.8);
/// assert!((frame.to_local(frame.to_world(w)) - w).length() < 1e-15);
/// assert!((frame.tangent().cross(frame.bitangent()) - frame.normal()).length() < 1e-15);
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    x: DVec3,
    y: DVec3,
    z: DVec3,
}

impl Default for Frame {
    /// The identity frame: tangent `+x`, bitangent `+y`, normal `+z`.
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Frame {
    /// The identity frame (z-up).
    pub const IDENTITY: Frame = Frame {
        x: DVec3::X,
        y: DVec3::Y,
        z: DVec3::Z,
    };

    /// Accepted deviation of the normal's (and tangent's) length from 1.
    pub const UNIT_TOLERANCE: f64 = 1e-6;

    /// Builds a frame around the unit normal `n`, with an arbitrary but continuous-almost-everywhere
    /// tangent.
    ///
    /// The basis is the branchless construction of Duff et al., *Building an Orthonormal Basis,
    /// Revisited* (JCGT 2017), as in glam's `any_orthonormal_pair` and pbrt's `CoordinateSystem`.
    /// `n` is renormalised after validation.
    ///
    /// # Errors
    ///
    /// * [`Error::NonFiniteDirection`] (index 0) if a component is NaN or infinite;
    /// * [`Error::NonUnitDirection`] (index 0) if `| |n| − 1 | > 1e-6`.
    ///
    /// # Example
    ///
    /// ```
    /// use adaptive_bmc::frame::Frame;
    /// use glam::DVec3;
    ///
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let frame = Frame::from_normal(-DVec3::Z)?;
    /// assert_eq!(frame.normal(), -DVec3::Z);
    /// assert!(Frame::from_normal(DVec3::ZERO).is_err());
    /// # Ok(())
    /// # }
    /// ```
    pub fn from_normal(n: DVec3) -> Result<Frame> {
        let z = validate_unit(n, 0)?;
        let (x, y) = z.any_orthonormal_pair();
        Ok(Frame { x, y, z })
    }

    /// Builds a frame around the unit normal `n` whose tangent is `t` projected onto the plane
    /// orthogonal to `n` (Gram–Schmidt); the bitangent is `n × tangent`.
    ///
    /// `t` need not be unit or orthogonal to `n`, only finite and not parallel to it.
    ///
    /// # Errors
    ///
    /// * [`Error::NonFiniteDirection`] (index 0 for `n`, 1 for `t`);
    /// * [`Error::NonUnitDirection`] (index 0) if `n` is not of unit length (see
    ///   [`from_normal`](Self::from_normal));
    /// * [`Error::InvalidParameter`] `tangent` if `t` is zero or (numerically) parallel to `n`;
    ///   `value` is the sine of the angle between them.
    ///
    /// # Example
    ///
    /// ```
    /// use adaptive_bmc::frame::Frame;
    /// use glam::DVec3;
    ///
    /// # fn main() -> adaptive_bmc::Result<()> {
    /// let frame = Frame::from_normal_and_tangent(DVec3::Z, DVec3::new(1.0, 1.0, 5.0))?;
    /// let s = std::f64::consts::FRAC_1_SQRT_2;
    /// assert!((frame.tangent() - DVec3::new(s, s, 0.0)).length() < 1e-15);
    /// assert!(Frame::from_normal_and_tangent(DVec3::Z, DVec3::Z).is_err());
    /// # Ok(())
    /// # }
    /// ```
    pub fn from_normal_and_tangent(n: DVec3, t: DVec3) -> Result<Frame> {
        let z = validate_unit(n, 0)?;
        if !t.is_finite() {
            return Err(Error::NonFiniteDirection {
                index: 1,
                value: t.to_array(),
            });
        }
        let t_len = t.length();
        let projected = t - t.dot(z) * z;
        let p_len = projected.length();
        // Sine of the angle between t and n (NaN-free: 0 for a zero tangent).
        let sine = if t_len > 0.0 && t_len.is_finite() {
            p_len / t_len
        } else {
            0.0
        };
        if sine.is_nan() || sine <= 1e-9 || !p_len.is_finite() {
            return Err(Error::InvalidParameter {
                name: "tangent",
                value: sine,
                reason: "the tangent must be finite, non-zero and not parallel to the normal",
            });
        }
        let x = projected / p_len;
        // Re-orthogonalise once more against rounding in the projection.
        let x = (x - x.dot(z) * z).normalize();
        let y = z.cross(x);
        Ok(Frame { x, y, z })
    }

    /// A frame from an already orthonormal, right-handed basis (checked only in debug builds):
    /// for callers that build the basis themselves (the canonical frame of a glossy view).
    pub(crate) fn from_orthonormal_unchecked(x: DVec3, y: DVec3, z: DVec3) -> Frame {
        debug_assert!(
            (x.length() - 1.0).abs() < 1e-9
                && (z.length() - 1.0).abs() < 1e-9
                && (x.cross(y) - z).length() < 1e-9,
            "not an orthonormal right-handed basis: {x} {y} {z}"
        );
        Frame { x, y, z }
    }

    /// World → local: the coordinates `(w·tangent, w·bitangent, w·normal)`.
    #[must_use]
    #[inline]
    pub fn to_local(&self, w: DVec3) -> DVec3 {
        DVec3::new(w.dot(self.x), w.dot(self.y), w.dot(self.z))
    }

    /// Local → world: `w.x · tangent + w.y · bitangent + w.z · normal`.
    #[must_use]
    #[inline]
    pub fn to_world(&self, w: DVec3) -> DVec3 {
        self.x * w.x + self.y * w.y + self.z * w.z
    }

    /// The normal (local `z` axis).
    #[must_use]
    #[inline]
    pub fn normal(&self) -> DVec3 {
        self.z
    }

    /// The tangent (local `x` axis).
    #[must_use]
    #[inline]
    pub fn tangent(&self) -> DVec3 {
        self.x
    }

    /// The bitangent (local `y` axis), `normal × tangent`.
    #[must_use]
    #[inline]
    pub fn bitangent(&self) -> DVec3 {
        self.y
    }
}

/// Checks that `v` is finite and of unit length within [`Frame::UNIT_TOLERANCE`], and renormalises.
#[inline]
pub(crate) fn validate_unit(v: DVec3, index: usize) -> Result<DVec3> {
    if !v.is_finite() {
        return Err(Error::NonFiniteDirection {
            index,
            value: v.to_array(),
        });
    }
    let length = v.length();
    if length.is_nan() || (length - 1.0).abs() > Frame::UNIT_TOLERANCE {
        return Err(Error::NonUnitDirection {
            index,
            length,
            tolerance: Frame::UNIT_TOLERANCE,
        });
    }
    Ok(v / length)
}
