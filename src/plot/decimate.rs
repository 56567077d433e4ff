//! Point decimation in pixel space, so figures stay small and keep their shape.
//!
//! Both functions take points already mapped to pixels and keep every point a
//! viewer could tell apart from the reduced line.

/// Decimates a time series (x ascending): within each `bucket_px` wide column
/// keeps the first, the lowest, the highest and the last point, in x order.
/// The drawn line then covers the same vertical extent in every column, so
/// spikes and plateaus survive; at most four points per column remain.
pub fn min_max(points: &[(f64, f64)], bucket_px: f64) -> Vec<(f64, f64)> {
    if points.len() <= 4 {
        return points.to_vec();
    }
    let mut out = Vec::with_capacity(points.len().min(4096));
    let bucket_of = |x: f64| (x / bucket_px).floor() as i64;
    let mut start = 0;
    while start < points.len() {
        let b = bucket_of(points[start].0);
        let mut end = start + 1;
        while end < points.len() && bucket_of(points[end].0) == b {
            end += 1;
        }
        let col = &points[start..end];
        // In pixels y grows downwards; min/max of the value are max/min of y.
        let (mut lo, mut hi) = (0, 0);
        for (k, p) in col.iter().enumerate() {
            if p.1 < col[lo].1 {
                lo = k;
            }
            if p.1 > col[hi].1 {
                hi = k;
            }
        }
        let mut keep = [0, lo.min(hi), lo.max(hi), col.len() - 1];
        keep.sort_unstable();
        let mut last = usize::MAX;
        for k in keep {
            if k != last {
                out.push(col[k]);
                last = k;
            }
        }
        start = end;
    }
    out
}

/// Decimates a path in the plane: keeps a point when it is at least `min_px`
/// from the last kept one. The first and last points are always kept.
pub fn by_distance(points: &[(f64, f64)], min_px: f64) -> Vec<(f64, f64)> {
    let Some((&first, rest)) = points.split_first() else {
        return Vec::new();
    };
    let mut out = vec![first];
    let min2 = min_px * min_px;
    let mut kept = first;
    for (k, &p) in rest.iter().enumerate() {
        let dx = p.0 - kept.0;
        let dy = p.1 - kept.1;
        if dx * dx + dy * dy >= min2 || k == rest.len() - 1 {
            out.push(p);
            kept = p;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_max_keeps_extremes_of_each_column() {
        // 1000 points over 10 px: a spike at x = 5.3 must survive.
        let pts: Vec<(f64, f64)> = (0..1000)
            .map(|k| {
                let x = k as f64 / 100.0;
                let y = if k == 530 {
                    -50.0
                } else {
                    10.0 + (k % 7) as f64
                };
                (x, y)
            })
            .collect();
        let out = min_max(&pts, 1.0);
        assert!(out.len() <= 40, "{}", out.len());
        assert!(out.contains(&(5.3, -50.0)));
        assert_eq!(out.first(), pts.first());
        assert_eq!(out.last(), pts.last());
        assert!(out.windows(2).all(|w| w[0].0 <= w[1].0));
    }

    #[test]
    fn by_distance_drops_close_points_keeps_ends() {
        let pts: Vec<(f64, f64)> = (0..=100).map(|k| (k as f64, 0.0)).collect();
        let out = by_distance(&pts, 10.0);
        assert_eq!(out.len(), 11);
        assert_eq!(out.first(), Some(&(0.0, 0.0)));
        assert_eq!(out.last(), pts.last());
    }
}
