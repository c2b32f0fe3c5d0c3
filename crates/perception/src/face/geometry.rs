//! The pure half of the face engine: YuNet's output decoding, non-maximum suppression, and the
//! similarity transform that aligns a face on the embedder's template.

/// One detected face, in the pixels of the image it was found in.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    /// `[x, y, w, h]`.
    pub bbox: [f32; 4],
    /// Detector confidence, 0..1: the geometric mean of YuNet's class and objectness scores.
    pub score: f32,
    /// Right eye, left eye, nose tip, right and left mouth corner (image left to right for the eyes).
    pub landmarks: [[f32; 2]; 5],
}

impl Detection {
    /// The box's area in pixels² (a negative width or height counts as 0); faces are sorted by it.
    pub fn area(&self) -> f32 {
        self.bbox[2].max(0.0) * self.bbox[3].max(0.0)
    }

    fn iou(&self, other: &Detection) -> f32 {
        let [ax, ay, aw, ah] = self.bbox;
        let [bx, by, bw, bh] = other.bbox;
        let w = ((ax + aw).min(bx + bw) - ax.max(bx)).max(0.0);
        let h = ((ay + ah).min(by + bh) - ay.max(by)).max(0.0);
        let inter = w * h;
        let union = self.area() + other.area() - inter;
        if union > 0.0 { inter / union } else { 0.0 }
    }

    /// The detection in another image's pixels: `(x, y) → (x · factor, y · factor)`.
    pub fn scaled(&self, factor: f32) -> Detection {
        let [x, y, w, h] = self.bbox;
        Detection {
            bbox: [x * factor, y * factor, w * factor, h * factor],
            score: self.score,
            landmarks: self.landmarks.map(|[px, py]| [px * factor, py * factor]),
        }
    }

    /// The box in whole pixels, for events.
    pub fn pixel_box(&self) -> [i32; 4] {
        self.bbox.map(|v| v.round() as i32)
    }
}

/// YuNet's raw outputs for one stride: `cls` and `obj` `[N]`, `bbox` `[N·4]`, `kps` `[N·10]`,
/// N = (height / stride) · (width / stride), row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StrideOutputs<'a> {
    /// Cell size in input pixels: 8, 16 or 32, one for each of YuNet's heads.
    pub stride: usize,
    /// Per-cell face class score, `[N]`; clamped to 0..1 when decoded.
    pub cls: &'a [f32],
    /// Per-cell objectness score, `[N]`; clamped to 0..1 when decoded.
    pub obj: &'a [f32],
    /// Per-cell box `[cx, cy, log w, log h]` in stride units, `[N·4]`; the centre is relative to
    /// the cell's top-left corner.
    pub bbox: &'a [f32],
    /// Per-cell five landmarks as `[x, y]` pairs in stride units from the cell's top-left corner, `[N·10]`.
    pub kps: &'a [f32],
}

/// Decodes the faces of one stride scoring at least `threshold` (see `../shared/models/README.md`).
pub fn decode(outputs: &StrideOutputs<'_>, input_width: usize, threshold: f32, faces: &mut Vec<Detection>) {
    let s = outputs.stride as f32;
    let columns = input_width / outputs.stride;
    let cells = outputs.cls.len().min(outputs.obj.len()).min(outputs.bbox.len() / 4).min(outputs.kps.len() / 10);
    for index in 0..cells {
        let score = (outputs.cls[index].clamp(0.0, 1.0) * outputs.obj[index].clamp(0.0, 1.0)).sqrt();
        if score < threshold {
            continue;
        }
        let (row, column) = ((index / columns) as f32, (index % columns) as f32);
        let b = &outputs.bbox[index * 4..index * 4 + 4];
        let (cx, cy) = ((column + b[0]) * s, (row + b[1]) * s);
        let (w, h) = (b[2].exp() * s, b[3].exp() * s);
        let k = &outputs.kps[index * 10..index * 10 + 10];
        let landmarks = std::array::from_fn(|point| [(k[2 * point] + column) * s, (k[2 * point + 1] + row) * s]);
        faces.push(Detection { bbox: [cx - w / 2.0, cy - h / 2.0, w, h], score, landmarks });
    }
}

/// Greedy non-maximum suppression: the best-scoring face wins each overlap above `iou`.
/// Returns the kept faces, largest first.
pub fn suppress(mut faces: Vec<Detection>, iou: f32) -> Vec<Detection> {
    faces.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut kept: Vec<Detection> = Vec::new();
    for face in faces {
        if kept.iter().all(|other| other.iou(&face) <= iou) {
            kept.push(face);
        }
    }
    kept.sort_by(|a, b| b.area().total_cmp(&a.area()));
    kept
}

/// A 2-D similarity transform: `p' = [a -b; b a] p + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    /// Scale times the cosine of the rotation angle.
    pub a: f32,
    /// Scale times the sine of the rotation angle.
    pub b: f32,
    /// Translation along x, in the target's pixels.
    pub tx: f32,
    /// Translation along y, in the target's pixels.
    pub ty: f32,
}

impl Similarity {
    /// The least-squares similarity mapping `from` onto `to` (Umeyama, without reflection).
    pub fn estimate(from: &[[f32; 2]], to: &[[f32; 2]]) -> Similarity {
        let n = from.len().min(to.len()).max(1) as f32;
        let mean = |points: &[[f32; 2]]| {
            let (x, y) = points.iter().fold((0.0, 0.0), |(x, y), p| (x + p[0], y + p[1]));
            [x / n, y / n]
        };
        let (mf, mt) = (mean(from), mean(to));
        let (mut dot, mut cross, mut norm) = (0.0f32, 0.0f32, 0.0f32);
        for (p, q) in from.iter().zip(to) {
            let (px, py) = (p[0] - mf[0], p[1] - mf[1]);
            let (qx, qy) = (q[0] - mt[0], q[1] - mt[1]);
            dot += px * qx + py * qy;
            cross += px * qy - py * qx;
            norm += px * px + py * py;
        }
        let (a, b) = if norm > 0.0 { (dot / norm, cross / norm) } else { (1.0, 0.0) };
        Similarity { a, b, tx: mt[0] - (a * mf[0] - b * mf[1]), ty: mt[1] - (b * mf[0] + a * mf[1]) }
    }

    /// Maps the point `[x, y]`; for a transform from [`Similarity::estimate`], from `from`'s space into `to`'s.
    pub fn apply(&self, [x, y]: [f32; 2]) -> [f32; 2] {
        [self.a * x - self.b * y + self.tx, self.b * x + self.a * y + self.ty]
    }

    /// The inverse transform (template → image).
    pub fn inverse(&self) -> Similarity {
        let det = self.a * self.a + self.b * self.b;
        let (a, b) = if det > 0.0 { (self.a / det, -self.b / det) } else { (1.0, 0.0) };
        let [tx, ty] = [-(a * self.tx - b * self.ty), -(b * self.tx + a * self.ty)];
        Similarity { a, b, tx, ty }
    }
}

/// dlib's 150×150 template for YuNet's five points.
pub const DLIB_TEMPLATE: [[f32; 2]; 5] =
    [[47.549, 46.599], [100.476, 46.599], [74.013, 76.563], [50.415, 103.023], [97.610, 103.023]];

/// SFace's 112×112 template (OpenCV's `alignCrop`).
pub const SFACE_TEMPLATE: [[f32; 2]; 5] =
    [[38.2946, 51.6963], [73.5318, 51.5014], [56.0252, 71.7366], [41.5493, 92.3655], [70.7299, 92.2041]];

/// Samples an aligned `size`×`size` crop of an interleaved RGB image into planar channels
/// (`order` picks the source channel of each plane), bilinearly, black outside the image.
pub fn aligned_crop(
    rgb: &[u8],
    width: usize,
    height: usize,
    to_template: Similarity,
    size: usize,
    order: [usize; 3],
) -> Vec<f32> {
    let back = to_template.inverse();
    let mut planes = vec![0.0f32; 3 * size * size];
    let pixel = |x: isize, y: isize, channel: usize| -> f32 {
        if x < 0 || y < 0 || x as usize >= width || y as usize >= height {
            0.0
        } else {
            f32::from(rgb[(y as usize * width + x as usize) * 3 + channel])
        }
    };
    for v in 0..size {
        for u in 0..size {
            let [x, y] = back.apply([u as f32, v as f32]);
            let (x0, y0) = (x.floor(), y.floor());
            let (fx, fy) = (x - x0, y - y0);
            let (x0, y0) = (x0 as isize, y0 as isize);
            for (plane, &channel) in order.iter().enumerate() {
                let top = pixel(x0, y0, channel) * (1.0 - fx) + pixel(x0 + 1, y0, channel) * fx;
                let bottom = pixel(x0, y0 + 1, channel) * (1.0 - fx) + pixel(x0 + 1, y0 + 1, channel) * fx;
                planes[plane * size * size + v * size + u] = top * (1.0 - fy) + bottom * fy;
            }
        }
    }
    planes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cell_decodes_to_its_box_score_and_landmarks() {
        // A 64×32 input at stride 32: 2 columns, 1 row; the face is in cell 1 (column 1).
        let cls = [0.1, 0.81];
        let obj = [0.1, 1.0];
        let bbox = [0.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.0, 0.0];
        let kps = [[0.0; 10], [0.25, 0.25, 0.75, 0.25, 0.5, 0.5, 0.25, 0.75, 0.75, 0.75]].concat();
        let outputs = StrideOutputs { stride: 32, cls: &cls, obj: &obj, bbox: &bbox, kps: &kps };
        let mut faces = Vec::new();
        decode(&outputs, 64, 0.8, &mut faces);
        assert_eq!(faces.len(), 1);
        let face = &faces[0];
        assert!((face.score - 0.9).abs() < 1e-6);
        // centre ((1 + 0.5)·32, (0 + 0.5)·32) = (48, 16), size e^0·32 = 32.
        assert_eq!(face.bbox, [32.0, 0.0, 32.0, 32.0]);
        assert_eq!(face.landmarks[0], [40.0, 8.0]);
        assert_eq!(face.landmarks[4], [56.0, 24.0]);
    }

    #[test]
    fn suppression_keeps_the_best_of_an_overlap_and_orders_by_size() {
        let face =
            |x: f32, size: f32, score: f32| Detection { bbox: [x, 0.0, size, size], score, landmarks: [[0.0; 2]; 5] };
        let kept = suppress(vec![face(0.0, 10.0, 0.9), face(1.0, 10.0, 0.95), face(50.0, 30.0, 0.85)], 0.3);
        assert_eq!(kept.len(), 2);
        assert_eq!(kept[0].bbox[2], 30.0, "largest first");
        assert_eq!(kept[1].score, 0.95, "the better of the overlapping pair");
    }

    #[test]
    fn the_similarity_maps_a_scaled_rotated_template_back_exactly() {
        let truth = Similarity { a: 1.2, b: 0.3, tx: 5.0, ty: -7.0 };
        let from: Vec<[f32; 2]> = DLIB_TEMPLATE.iter().map(|&p| truth.inverse().apply(p)).collect();
        let estimated = Similarity::estimate(&from, &DLIB_TEMPLATE);
        for (p, q) in from.iter().zip(DLIB_TEMPLATE) {
            let mapped = estimated.apply(*p);
            assert!((mapped[0] - q[0]).abs() < 1e-3 && (mapped[1] - q[1]).abs() < 1e-3, "{mapped:?} vs {q:?}");
        }
    }

    #[test]
    fn an_identity_crop_copies_the_pixels_into_planes() {
        let (width, height) = (4, 4);
        let rgb: Vec<u8> = (0..width * height).flat_map(|i| [i as u8, 100, 200]).collect();
        let identity = Similarity { a: 1.0, b: 0.0, tx: 0.0, ty: 0.0 };
        let planes = aligned_crop(&rgb, width, height, identity, 4, [2, 1, 0]);
        assert_eq!(planes[5], 200.0, "first plane: the blue channel");
        assert_eq!(planes[16 + 5], 100.0);
        assert_eq!(planes[32 + 5], 5.0, "third plane: red, pixel (1, 1)");
    }
}
