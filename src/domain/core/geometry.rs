//! Rigid transforms, pinhole intrinsics and the pixel-centre conventions.
//!
//! Naming follows COLMAP: a transform called `b_from_a` maps points expressed
//! in frame `a` to frame `b` (`x_in_b = b_from_a * x_in_a`), and transforms
//! compose as `c_from_a = c_from_b * b_from_a`. Lengths are millimetres
//! everywhere in scaredc (SCARED's unit) unless a name says otherwise (COLMAP's
//! arbitrary model units are called `unscaled`).
//!
//! Pixel coordinates are in the **OpenCV convention**: the centre of the
//! top-left pixel is at (0, 0), so pixel (i, j) covers [i-0.5, i+0.5) x
//! [j-0.5, j+0.5). SCARED's calibration is in this convention. COLMAP puts the
//! centre of the top-left pixel at (0.5, 0.5); [`PinholeIntrinsics::to_colmap`]
//! and [`PinholeIntrinsics::from_colmap`] convert exactly (cx_colmap =
//! cx_opencv + 0.5, same for cy).

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3,
};
use serde::{Deserialize, Serialize};

/// A proper rigid transform (rotation + translation, translation in mm).
///
/// The name of a binding says which frames it maps between (`cam_from_world`,
/// `frame_from_kf`); the type only guarantees the rotation is orthonormal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rigid3(pub Isometry3<f64>);

/// Why a 4x4 matrix is not a rigid transform.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RigidError {
    #[error("bottom row is not [0 0 0 1]")]
    BadBottomRow,
    #[error("rotation block is not orthonormal (|R^T R - I| = {0:.3e})")]
    NotOrthonormal(f64),
    #[error("rotation block has determinant {0:.6}, expected +1")]
    Reflection(f64),
    #[error("it holds a non-finite value ({0})")]
    NotFinite(f64),
}

impl Rigid3 {
    pub fn identity() -> Self {
        Rigid3(Isometry3::identity())
    }

    pub fn from_rotation_translation(
        rotation: UnitQuaternion<f64>,
        translation: Vector3<f64>,
    ) -> Self {
        Rigid3(Isometry3::from_parts(
            Translation3::from(translation),
            rotation,
        ))
    }

    /// From COLMAP's image record: quaternion (qw, qx, qy, qz) and translation
    /// of `cam_from_world`.
    pub fn from_colmap(qvec: [f64; 4], tvec: [f64; 3]) -> Self {
        let q = nalgebra::Quaternion::new(qvec[0], qvec[1], qvec[2], qvec[3]);
        Self::from_rotation_translation(UnitQuaternion::from_quaternion(q), Vector3::from(tvec))
    }

    /// COLMAP's (qw, qx, qy, qz) and translation.
    pub fn to_colmap(&self) -> ([f64; 4], [f64; 3]) {
        let q = self.0.rotation.quaternion();
        let t = self.0.translation.vector;
        ([q.w, q.i, q.j, q.k], [t.x, t.y, t.z])
    }

    /// Accepts a matrix whose rotation block is orthonormal to `tol`
    /// (SCARED's poses are stored as float and drift from exact orthonormality).
    pub fn from_matrix4(m: &Matrix4<f64>, tol: f64) -> Result<Self, RigidError> {
        // Before any arithmetic: with a NaN or an infinity the orthonormality
        // test passes (NaN compares false) and the rotation's iterative
        // extraction never converges (a hang found by the fuzz run).
        if let Some(v) = m.iter().find(|v| !v.is_finite()) {
            return Err(RigidError::NotFinite(*v));
        }
        let bottom = m.fixed_view::<1, 4>(3, 0);
        if (bottom - nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0))
            .abs()
            .max()
            > 1e-9
        {
            return Err(RigidError::BadBottomRow);
        }
        let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
        let err = (r.transpose() * r - Matrix3::identity()).abs().max();
        if err > tol {
            return Err(RigidError::NotOrthonormal(err));
        }
        let det = r.determinant();
        if det < 0.0 {
            return Err(RigidError::Reflection(det));
        }
        let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
        let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
        Ok(Self::from_rotation_translation(rot, t))
    }

    pub fn to_matrix4(&self) -> Matrix4<f64> {
        self.0.to_homogeneous()
    }

    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        self.0.rotation.to_rotation_matrix().into_inner()
    }

    pub fn translation(&self) -> Vector3<f64> {
        self.0.translation.vector
    }

    pub fn inverse(&self) -> Self {
        Rigid3(self.0.inverse())
    }

    pub fn transform_point(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.0.transform_point(&Point3::from(*x)).coords
    }

    /// The same rotation with the translation multiplied by `s` (the paper's
    /// metric pose T_i = (R_i, s t_i), eq. 2; for `cam_from_world` this scales
    /// the world, which is the same as scaling camera centres).
    pub fn with_scaled_translation(&self, s: f64) -> Self {
        Self::from_rotation_translation(self.0.rotation, self.translation() * s)
    }

    /// Rotation angle of `self` in degrees.
    pub fn angle_deg(&self) -> f64 {
        self.0.rotation.angle().to_degrees()
    }
}

impl std::ops::Mul for Rigid3 {
    type Output = Rigid3;
    /// `c_from_a = c_from_b * b_from_a`.
    fn mul(self, rhs: Rigid3) -> Rigid3 {
        Rigid3(self.0 * rhs.0)
    }
}

/// Camera centre in world coordinates of a `cam_from_world` transform.
pub fn camera_centre(cam_from_world: &Rigid3) -> Vector3<f64> {
    cam_from_world.inverse().translation()
}

/// Pinhole intrinsics in the OpenCV pixel convention (see the module doc).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PinholeIntrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl PinholeIntrinsics {
    pub fn from_matrix(k: &Matrix3<f64>, width: u32, height: u32) -> Self {
        PinholeIntrinsics {
            width,
            height,
            fx: k[(0, 0)],
            fy: k[(1, 1)],
            cx: k[(0, 2)],
            cy: k[(1, 2)],
        }
    }

    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// COLMAP PINHOLE params `fx, fy, cx, cy` (top-left pixel centre at 0.5).
    pub fn to_colmap(&self) -> [f64; 4] {
        [self.fx, self.fy, self.cx + 0.5, self.cy + 0.5]
    }

    /// Inverse of [`to_colmap`](Self::to_colmap).
    pub fn from_colmap(params: [f64; 4], width: u32, height: u32) -> Self {
        PinholeIntrinsics {
            width,
            height,
            fx: params[0],
            fy: params[1],
            cx: params[2] - 0.5,
            cy: params[3] - 0.5,
        }
    }

    /// Intrinsics of the same camera with the image resized by `s` (pixel
    /// edges scale, so centres map as u' = s (u + 0.5) - 0.5).
    pub fn scaled(&self, s: f64) -> Self {
        PinholeIntrinsics {
            width: (self.width as f64 * s).round() as u32,
            height: (self.height as f64 * s).round() as u32,
            fx: self.fx * s,
            fy: self.fy * s,
            cx: s * (self.cx + 0.5) - 0.5,
            cy: s * (self.cy + 0.5) - 0.5,
        }
    }

    /// Pixel position (OpenCV convention) of a camera-frame point, or `None`
    /// if it is not in front of the camera.
    pub fn project(&self, x_in_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        if x_in_cam.z <= 0.0 {
            return None;
        }
        Some(Vector2::new(
            self.fx * x_in_cam.x / x_in_cam.z + self.cx,
            self.fy * x_in_cam.y / x_in_cam.z + self.cy,
        ))
    }

    /// Camera-frame point at pixel (u, v) with depth `z` (mm along the optical axis).
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z)
    }

    /// Nearest pixel of a continuous position, or `None` outside the image.
    /// Rounds (not floor): pixel i covers [i-0.5, i+0.5).
    pub fn pixel_of(&self, uv: &Vector2<f64>) -> Option<(u32, u32)> {
        let (x, y) = ((uv.x + 0.5).floor(), (uv.y + 0.5).floor());
        if x < 0.0 || y < 0.0 || x >= self.width as f64 || y >= self.height as f64 {
            return None;
        }
        Some((x as u32, y as u32))
    }
}

/// Brown-Conrady distortion as OpenCV orders it: k1 k2 p1 p2 k3.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl Distortion {
    pub fn from_slice(d: &[f64; 5]) -> Self {
        Distortion {
            k1: d[0],
            k2: d[1],
            p1: d[2],
            p2: d[3],
            k3: d[4],
        }
    }

    pub fn to_array(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    /// Distorts normalised image coordinates (OpenCV's model).
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let radial = 1.0 + self.k1 * r2 + self.k2 * r2 * r2 + self.k3 * r2 * r2 * r2;
        let xd = x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
        (xd, yd)
    }
}

/// A calibrated stereo rig: SCARED's M1 D1 M2 D2 R T.
///
/// `right_from_left` is OpenCV's (R, T): x_in_right = R x_in_left + T, T in mm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StereoCalibration {
    pub left: PinholeIntrinsics,
    pub left_distortion: Distortion,
    pub right: PinholeIntrinsics,
    pub right_distortion: Distortion,
    pub right_from_left: Rigid3,
}

impl StereoCalibration {
    /// Baseline length in mm.
    pub fn baseline_mm(&self) -> f64 {
        self.right_from_left.translation().norm()
    }

    /// The same rig with both images resized by `s`.
    pub fn scaled(&self, s: f64) -> Self {
        StereoCalibration {
            left: self.left.scaled(s),
            right: self.right.scaled(s),
            ..*self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k() -> PinholeIntrinsics {
        PinholeIntrinsics {
            width: 1280,
            height: 1024,
            fx: 1035.3,
            fy: 1035.1,
            cx: 596.96,
            cy: 520.41,
        }
    }

    #[test]
    fn colmap_convention_is_half_pixel_shift() {
        let c = k().to_colmap();
        assert!((c[2] - 597.46).abs() < 1e-12 && (c[3] - 520.91).abs() < 1e-12);
        assert_eq!(PinholeIntrinsics::from_colmap(c, 1280, 1024), k());
    }

    #[test]
    fn project_unproject_round_trip() {
        let k = k();
        let x = k.unproject(100.25, 900.75, 87.5);
        let uv = k.project(&x).unwrap();
        assert!((uv.x - 100.25).abs() < 1e-9 && (uv.y - 900.75).abs() < 1e-9);
        assert!(k.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn pixel_of_rounds_not_floors() {
        let k = k();
        assert_eq!(k.pixel_of(&Vector2::new(10.6, 3.4)), Some((11, 3)));
        assert_eq!(k.pixel_of(&Vector2::new(-0.4, 0.0)), Some((0, 0)));
        assert_eq!(k.pixel_of(&Vector2::new(-0.6, 0.0)), None);
        assert_eq!(k.pixel_of(&Vector2::new(1279.49, 0.0)), Some((1279, 0)));
        assert_eq!(k.pixel_of(&Vector2::new(1279.5, 0.0)), None);
    }

    #[test]
    fn scaled_intrinsics_keep_pixel_edges() {
        let k = k();
        let h = k.scaled(0.5);
        assert_eq!((h.width, h.height), (640, 512));
        // The image's left edge (u = -0.5) maps to the new left edge.
        let x = k.unproject(-0.5, -0.5, 1.0);
        let uv = h.project(&x).unwrap();
        assert!((uv.x + 0.5).abs() < 1e-12 && (uv.y + 0.5).abs() < 1e-12);
    }

    #[test]
    fn compose_and_invert() {
        let b_from_a = Rigid3::from_rotation_translation(
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
            Vector3::new(1.0, 2.0, 3.0),
        );
        let c_from_b = Rigid3::from_rotation_translation(
            UnitQuaternion::from_euler_angles(-0.05, 0.02, 0.4),
            Vector3::new(-4.0, 0.5, 9.0),
        );
        let c_from_a = c_from_b * b_from_a;
        let x_in_a = Vector3::new(0.3, -0.7, 55.0);
        let direct = c_from_b.transform_point(&b_from_a.transform_point(&x_in_a));
        assert!((c_from_a.transform_point(&x_in_a) - direct).norm() < 1e-12);
        let back = c_from_a.inverse().transform_point(&direct);
        assert!((back - x_in_a).norm() < 1e-12);
        let m = c_from_a.to_matrix4();
        let again = Rigid3::from_matrix4(&m, 1e-9).unwrap();
        assert!((again.to_matrix4() - m).abs().max() < 1e-12);
    }

    #[test]
    fn from_matrix4_rejects_non_rigid() {
        let mut m = Matrix4::identity();
        m[(0, 0)] = 2.0;
        assert!(matches!(
            Rigid3::from_matrix4(&m, 1e-4),
            Err(RigidError::NotOrthonormal(_))
        ));
        let mut m = Matrix4::identity();
        m[(0, 0)] = -1.0;
        assert!(matches!(
            Rigid3::from_matrix4(&m, 1e-4),
            Err(RigidError::Reflection(_))
        ));
    }

    #[test]
    fn colmap_quaternion_round_trip() {
        let t = Rigid3::from_rotation_translation(
            UnitQuaternion::from_euler_angles(0.3, 0.1, -0.2),
            Vector3::new(0.1, 0.2, 0.3),
        );
        let (q, tv) = t.to_colmap();
        let back = Rigid3::from_colmap(q, tv);
        assert!((back.to_matrix4() - t.to_matrix4()).abs().max() < 1e-12);
    }
}
