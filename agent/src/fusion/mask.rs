//! A binary image mask of pixels where dynamic obstacles may be: no features are extracted there and the
//! depth is invalidated.

use af_common::dataset::DepthImage;
use nalgebra::Vector2;

/// One byte per pixel, row-major; non-zero = masked. This is the layout the ORB extractor takes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    width: usize,
    height: usize,
    data: Vec<u8>,
}

impl Mask {
    /// An empty mask (nothing masked).
    pub fn new(width: usize, height: usize) -> Self {
        Self { width, height, data: vec![0; width * height] }
    }

    /// From a grey image of the same layout (the simulator's masks: 255 = dynamic object); any non-zero
    /// pixel is masked.
    pub fn from_bytes(width: usize, height: usize, bytes: &[u8]) -> Option<Self> {
        (bytes.len() == width * height).then(|| Self {
            width,
            height,
            data: bytes.iter().map(|&b| (b != 0) as u8).collect(),
        })
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    pub fn as_bytes(&self) -> &[u8] {
        &self.data
    }

    #[inline]
    pub fn get(&self, u: usize, v: usize) -> bool {
        self.data[v * self.width + u] != 0
    }

    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&b| b != 0).count()
    }

    pub fn is_empty(&self) -> bool {
        self.data.iter().all(|&b| b == 0)
    }

    /// Fraction of the image that is masked.
    pub fn fraction(&self) -> f64 {
        if self.data.is_empty() { 0.0 } else { self.count() as f64 / self.data.len() as f64 }
    }

    pub fn clear(&mut self) {
        self.data.fill(0);
    }

    /// Columns `u0..=u1` clipped to the image, or `None` when none are left.
    fn clip_columns(&self, u0: i64, u1: i64) -> Option<(usize, usize)> {
        let (lo, hi) = (u0.max(0), u1.min(self.width as i64 - 1));
        (lo <= hi).then(|| (lo as usize, hi as usize))
    }

    /// Masks the columns `u0..=u1` (clipped to the image) over the full height: a vertical band.
    pub fn fill_columns(&mut self, u0: i64, u1: i64) {
        let Some((lo, hi)) = self.clip_columns(u0, u1) else { return };
        for row in self.data.chunks_exact_mut(self.width) {
            row[lo..=hi].fill(1);
        }
    }

    /// Masks the pixels of columns `u0..=u1` (clipped) that are not measured beyond `far` metres: nearer
    /// surfaces and pixels without depth (an obstacle closer than the sensor's range has none). What lies
    /// further is background seen past an obstacle and stays usable.
    pub fn fill_columns_nearer(&mut self, u0: i64, u1: i64, depth: &DepthImage, far: f64) {
        debug_assert_eq!(depth.data.len(), self.data.len());
        let Some((lo, hi)) = self.clip_columns(u0, u1) else { return };
        let far = far as f32;
        for (row, zs) in self.data.chunks_exact_mut(self.width).zip(depth.data.chunks_exact(self.width)) {
            for (m, &z) in row[lo..=hi].iter_mut().zip(&zs[lo..=hi]) {
                // `!(z > 0)` also catches NaN: no usable depth.
                if !(z > 0.0) || z <= far {
                    *m = 1;
                }
            }
        }
    }

    /// Masks the `w x h` pixels from `(u, v)`, clipped to the image.
    pub fn fill_rect(&mut self, u: usize, v: usize, w: usize, h: usize) {
        let (u1, v1) = ((u + w).min(self.width), (v + h).min(self.height));
        if u >= u1 {
            return;
        }
        for row in v.min(v1)..v1 {
            self.data[row * self.width + u..row * self.width + u1].fill(1);
        }
    }

    /// Masks the pixels whose centres lie inside a convex polygon (vertices in either winding order, pixel
    /// coordinates, possibly far outside the image).
    pub fn fill_convex_polygon(&mut self, poly: &[Vector2<f64>]) {
        if poly.len() < 3 {
            return;
        }
        let ymin = poly.iter().map(|p| p.y).fold(f64::INFINITY, f64::min);
        let ymax = poly.iter().map(|p| p.y).fold(f64::NEG_INFINITY, f64::max);
        let r0 = ymin.ceil().max(0.0);
        let r1 = ymax.floor().min(self.height as f64 - 1.0);
        if !(r0 <= r1) {
            return;
        }
        for r in r0 as usize..=r1 as usize {
            let y = r as f64;
            // A scanline crosses a convex polygon in one interval: the extremes of the edge crossings.
            let mut xl = f64::INFINITY;
            let mut xr = f64::NEG_INFINITY;
            for k in 0..poly.len() {
                let (a, b) = (poly[k], poly[(k + 1) % poly.len()]);
                if (a.y <= y && b.y >= y) || (b.y <= y && a.y >= y) {
                    if (b.y - a.y).abs() < 1e-12 {
                        xl = xl.min(a.x.min(b.x));
                        xr = xr.max(a.x.max(b.x));
                    } else {
                        let x = a.x + (y - a.y) / (b.y - a.y) * (b.x - a.x);
                        xl = xl.min(x);
                        xr = xr.max(x);
                    }
                }
            }
            if xl > xr {
                continue;
            }
            let c0 = xl.ceil().max(0.0);
            let c1 = xr.floor().min(self.width as f64 - 1.0);
            if c0 <= c1 {
                let row = &mut self.data[r * self.width..(r + 1) * self.width];
                row[c0 as usize..=c1 as usize].fill(1);
            }
        }
    }

    /// Adds every pixel masked in `other` (same size).
    pub fn union(&mut self, other: &Mask) {
        debug_assert_eq!((self.width, self.height), (other.width, other.height));
        for (a, &b) in self.data.iter_mut().zip(&other.data) {
            *a |= (b != 0) as u8;
        }
    }

    /// Grows the mask by `margin` pixels in every direction (a square structuring element), so that
    /// features whose patches reach into an obstacle, and the obstacle's uncertain outline, are excluded.
    pub fn dilate(&mut self, margin: usize) {
        if margin == 0 || self.data.is_empty() {
            return;
        }
        let (w, h) = (self.width, self.height);
        // Separable: rows, then columns, each with a running count of masked pixels in the window.
        let mut tmp = vec![0u8; w * h];
        for v in 0..h {
            let row = &self.data[v * w..(v + 1) * w];
            dilate_line(row.iter().copied(), w, margin, |u, x| tmp[v * w + u] = x);
        }
        for u in 0..w {
            let col: Vec<u8> = (0..h).map(|v| tmp[v * w + u]).collect();
            let data = &mut self.data;
            dilate_line(col.into_iter(), h, margin, |v, x| data[v * w + u] = x);
        }
    }

    /// Unmasks the pixels whose measured depth lies beyond `far` (pixels without depth stay masked).
    pub fn clear_beyond(&mut self, depth: &DepthImage, far: f64) {
        debug_assert_eq!(depth.data.len(), self.data.len());
        let far = far as f32;
        for (m, &z) in self.data.iter_mut().zip(&depth.data) {
            if z > far {
                *m = 0;
            }
        }
    }

    /// Invalidates (sets to 0) the depth of every masked pixel: a moving object must not enter the map
    /// through depth either.
    pub fn invalidate_depth(&self, depth: &mut DepthImage) {
        debug_assert_eq!(depth.data.len(), self.data.len());
        for (d, &m) in depth.data.iter_mut().zip(&self.data) {
            if m != 0 {
                *d = 0.0;
            }
        }
    }
}

/// 1-D dilation with a window of `margin` on each side, via a running sum.
fn dilate_line(line: impl Iterator<Item = u8>, n: usize, margin: usize, mut put: impl FnMut(usize, u8)) {
    let vals: Vec<u8> = line.collect();
    let mut prefix = vec![0u32; n + 1];
    for i in 0..n {
        prefix[i + 1] = prefix[i] + (vals[i] != 0) as u32;
    }
    for i in 0..n {
        let lo = i.saturating_sub(margin);
        let hi = (i + margin + 1).min(n);
        put(i, (prefix[hi] > prefix[lo]) as u8);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_are_clipped_and_counted() {
        let mut m = Mask::new(10, 4);
        m.fill_columns(-3, 1);
        m.fill_columns(8, 20);
        assert_eq!(m.count(), 4 * (2 + 2));
        assert!(m.get(0, 3) && m.get(1, 0) && !m.get(2, 0) && m.get(9, 2));
        assert!((m.fraction() - 0.4).abs() < 1e-12);
        let mut e = Mask::new(10, 4);
        e.fill_columns(5, 4);
        assert!(e.is_empty());
    }

    #[test]
    fn polygon_fill_matches_the_area() {
        // A 40 x 20 axis-aligned rectangle, with pixel centres counted inclusively on the border.
        let mut m = Mask::new(100, 100);
        let rect =
            [Vector2::new(10.0, 10.0), Vector2::new(50.0, 10.0), Vector2::new(50.0, 30.0), Vector2::new(10.0, 30.0)];
        m.fill_convex_polygon(&rect);
        assert_eq!(m.count(), 41 * 21);
        // A right triangle with legs of 60 pixels: about half of 60 x 60.
        let mut t = Mask::new(100, 100);
        t.fill_convex_polygon(&[Vector2::new(0.5, 0.5), Vector2::new(60.5, 0.5), Vector2::new(0.5, 60.5)]);
        let n = t.count() as f64;
        assert!((n - 1800.0).abs() < 70.0, "{n}");
        // A polygon far larger than the image covers all of it; one entirely outside covers nothing.
        let mut big = Mask::new(20, 10);
        big.fill_convex_polygon(&[Vector2::new(-1e6, -1e6), Vector2::new(1e6, -1e6), Vector2::new(0.0, 1e6)]);
        assert_eq!(big.count(), 200);
        let mut out = Mask::new(20, 10);
        out.fill_convex_polygon(&[Vector2::new(30.0, 0.0), Vector2::new(40.0, 0.0), Vector2::new(35.0, 9.0)]);
        assert!(out.is_empty());
    }

    #[test]
    fn dilation_grows_by_the_margin_and_union_combines() {
        let mut m = Mask::new(30, 20);
        m.data[10 * 30 + 15] = 1;
        m.dilate(3);
        assert_eq!(m.count(), 49);
        assert!(m.get(12, 7) && m.get(18, 13) && !m.get(11, 10) && !m.get(15, 14));
        let mut n = Mask::new(30, 20);
        n.fill_columns(0, 0);
        n.union(&m);
        assert_eq!(n.count(), 49 + 20);
        // At the image border the window is clipped, not wrapped.
        let mut b = Mask::new(30, 20);
        b.data[0] = 1;
        b.dilate(2);
        assert_eq!(b.count(), 9);
    }

    #[test]
    fn depth_gated_columns_keep_the_background() {
        let mut m = Mask::new(4, 3);
        // Rows: an obstacle at 1 m, a wall at 4 m behind it, no depth.
        let d =
            DepthImage::from_vec(4, 3, vec![1.0, 1.0, 1.0, 1.0, 4.0, 4.0, 2.5, 4.0, 0.0, 0.0, f32::NAN, 0.0]).unwrap();
        m.fill_columns_nearer(1, 7, &d, 2.5);
        let want = [0, 1, 1, 1, 0, 0, 1, 0, 0, 1, 1, 1];
        assert_eq!(m.as_bytes(), &want);
        m.fill_columns_nearer(-5, -1, &d, 9.0);
        assert_eq!(m.as_bytes(), &want);
    }

    #[test]
    fn background_beyond_a_body_is_unmasked() {
        let mut m = Mask::new(3, 2);
        m.fill_columns(0, 1);
        let d = DepthImage::from_vec(3, 2, vec![1.0, 3.0, 3.0, 0.0, f32::NAN, 1.0]).unwrap();
        m.clear_beyond(&d, 2.0);
        // The 3 m pixel goes; no depth (0 or NaN) stays masked; unmasked pixels stay unmasked.
        assert_eq!(m.as_bytes(), &[1, 0, 0, 1, 1, 0]);
    }

    #[test]
    fn depth_is_invalidated_under_the_mask() {
        let mut m = Mask::new(4, 2);
        m.fill_columns(1, 2);
        let mut d = DepthImage::from_vec(4, 2, vec![1.0; 8]).unwrap();
        m.invalidate_depth(&mut d);
        assert_eq!(d.data, vec![1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0]);
    }
}
