//! The pinhole camera of a view and the projector that the renderer and the voting share.

use crate::geometry::{DVec3, Vec3};

/// [`Camera::project`] prepared for many points. The renderer and everything that looks a
/// point's pixel up again (the voting) go through this one function, so they agree to the bit.
#[derive(Clone, Copy, Debug)]
pub struct Projector {
    position: Vec3,
    right: Vec3,
    down: Vec3,
    forward: Vec3,
    focal: f32,
    cx: f32,
    cy: f32,
    width: i64,
    height: i64,
}

impl Projector {
    /// Pixel coordinates (u, v) and depth of a local point, when in front of the camera
    /// (depth > 1 mm).
    #[inline(always)]
    pub fn project(&self, q: Vec3) -> Option<(f32, f32, f32)> {
        let v = q - self.position;
        let z = v.dot(self.forward);
        if z <= 1e-3 {
            return None;
        }
        Some((self.focal * v.dot(self.right) / z + self.cx, self.focal * v.dot(self.down) / z + self.cy, z))
    }

    /// The pixel (row-major index) that holds (u, v), when inside the image.
    #[inline(always)]
    pub fn pixel(&self, u: f32, v: f32) -> Option<u32> {
        let (x, y) = (ifloor(u), ifloor(v));
        (x >= 0 && y >= 0 && x < self.width && y < self.height).then_some((y * self.width + x) as u32)
    }

    /// The pixel that holds a local point's projection, when in front and inside.
    #[inline(always)]
    pub fn pixel_of(&self, q: Vec3) -> Option<u32> {
        self.project(q).and_then(|(u, v, _)| self.pixel(u, v))
    }
}

/// floor(x) as an integer without a libm call (baseline x86-64 has no SSE4.1 `roundss`, so
/// `f32::floor` is a function call; it was 7 % of a 5M-point render). Exact for |x| < 2^31.
#[inline(always)]
pub(crate) fn ifloor(x: f32) -> i64 {
    let i = x as i64;
    if (i as f32) > x {
        i - 1
    } else {
        i
    }
}

/// A pinhole camera (OpenCV convention: x right, y down, z forward), local frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Camera {
    /// Position.
    pub position: Vec3,
    /// Look-at point.
    pub target: Vec3,
    /// World up used to orient the image.
    pub up: Vec3,
    /// Horizontal field of view, degrees.
    pub fov_deg: f32,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
}

impl Camera {
    /// Rows of the world -> camera rotation: right, down, forward.
    pub fn basis(&self) -> [Vec3; 3] {
        let f = (self.target - self.position).normalize();
        let mut r = f.cross(self.up);
        if r.length_squared() < 1e-10 {
            r = f.cross(Vec3::X);
        }
        let r = r.normalize();
        let down = f.cross(r).normalize();
        [r, down, f]
    }

    /// Focal length in pixels (square pixels).
    pub fn focal(&self) -> f32 {
        self.width as f32 * 0.5 / (self.fov_deg.to_radians() * 0.5).tan()
    }

    /// Intrinsics K (row-major 3x3).
    pub fn intrinsics(&self) -> [[f64; 3]; 3] {
        let f = self.focal() as f64;
        [[f, 0.0, self.width as f64 * 0.5], [0.0, f, self.height as f64 * 0.5], [0.0, 0.0, 1.0]]
    }

    /// Camera coordinates of a local point.
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        let [r, d, f] = self.basis();
        let q = p - self.position;
        Vec3::new(q.dot(r), q.dot(d), q.dot(f))
    }

    /// Pixel coordinates (u, v) and depth of a local point, when in front of the camera.
    pub fn project(&self, p: Vec3) -> Option<(f32, f32, f32)> {
        self.projector().project(p)
    }

    /// The projection with its basis and focal length worked out once, for many points.
    pub fn projector(&self) -> Projector {
        let [right, down, forward] = self.basis();
        Projector {
            position: self.position,
            right,
            down,
            forward,
            focal: self.focal(),
            cx: self.width as f32 * 0.5,
            cy: self.height as f32 * 0.5,
            width: self.width as i64,
            height: self.height as i64,
        }
    }

    /// World -> camera 4x4 (row-major) in the scan's world coordinates, given the cloud origin.
    pub fn world_to_camera(&self, origin: DVec3) -> [[f64; 4]; 4] {
        let [r, d, f] = self.basis().map(|v| v.as_dvec3());
        let c = origin + self.position.as_dvec3();
        [[r.x, r.y, r.z, -r.dot(c)], [d.x, d.y, d.z, -d.dot(c)], [f.x, f.y, f.z, -f.dot(c)], [0.0, 0.0, 0.0, 1.0]]
    }

    /// True when every point projects inside the image with `margin` (fraction) to spare.
    pub(crate) fn sees_all(&self, pts: &[Vec3], margin: f32) -> bool {
        let tx = (self.fov_deg.to_radians() * 0.5).tan() * (1.0 - margin);
        let ty = tx * self.height as f32 / self.width as f32;
        pts.iter().all(|&p| {
            let c = self.to_camera(p);
            c.z > 0.0 && c.x.abs() <= tx * c.z && c.y.abs() <= ty * c.z
        })
    }
}
