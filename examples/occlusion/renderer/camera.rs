//! A pinhole camera (z up), one primary ray through each pixel centre.

use glam::DVec3;

/// A look-at pinhole camera.
#[derive(Clone, Copy, Debug)]
pub struct Camera {
    /// Eye position.
    pub eye: DVec3,
    /// Forward (unit).
    pub forward: DVec3,
    /// Right (unit).
    pub right: DVec3,
    /// Up (unit).
    pub up: DVec3,
    /// tan(vertical fov / 2).
    pub tan_half_fov: f64,
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
}

impl Camera {
    /// A camera at `eye` looking at `target`, vertical field of view `fov_deg`.
    pub fn look_at(eye: DVec3, target: DVec3, fov_deg: f64, width: usize, height: usize) -> Self {
        let forward = (target - eye).normalize();
        let right = forward.cross(DVec3::Z).normalize();
        let up = right.cross(forward);
        Camera {
            eye,
            forward,
            right,
            up,
            tan_half_fov: (fov_deg.to_radians() * 0.5).tan(),
            width: width.max(1),
            height: height.max(1),
        }
    }

    /// The unit direction through pixel `(x, y)` (row 0 at the top), at its centre.
    pub fn ray_dir(&self, x: usize, y: usize) -> DVec3 {
        let aspect = self.width as f64 / self.height as f64;
        let sx = ((x as f64 + 0.5) / self.width as f64 * 2.0 - 1.0) * self.tan_half_fov * aspect;
        let sy = (1.0 - (y as f64 + 0.5) / self.height as f64 * 2.0) * self.tan_half_fov;
        (self.forward + self.right * sx + self.up * sy).normalize()
    }
}
