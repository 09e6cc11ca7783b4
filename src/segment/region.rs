//! Regions of a binary map: 8-connected components, the main ones kept; and the
//! intersection over union of two masks.

/// The pixels of `on` (row-major, `side` wide) that belong to its largest 8-connected
/// region or to any region at least `share` of that one's size.
pub fn main_regions(on: &[bool], side: usize, share: f64) -> Vec<bool> {
    let mut label = vec![0usize; on.len()];
    let mut sizes = vec![0usize]; // label 0: background
    let mut stack = Vec::new();
    for start in 0..on.len() {
        if !on[start] || label[start] != 0 {
            continue;
        }
        let id = sizes.len();
        sizes.push(0);
        label[start] = id;
        stack.push(start);
        while let Some(i) = stack.pop() {
            sizes[id] += 1;
            let (x, y) = ((i % side) as isize, (i / side) as isize);
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx < 0 || ny < 0 || nx >= side as isize || ny as usize * side >= on.len() {
                        continue;
                    }
                    let j = ny as usize * side + nx as usize;
                    if on[j] && label[j] == 0 {
                        label[j] = id;
                        stack.push(j);
                    }
                }
            }
        }
    }
    let largest = sizes.iter().skip(1).copied().max().unwrap_or(0);
    let min = (largest as f64 * share).max(1.0);
    label.iter().map(|&l| l != 0 && sizes[l] as f64 >= min).collect()
}

/// |a and b| / |a or b|; 1 when both are empty. The masks must be the same size.
pub fn iou(a: &[bool], b: &[bool]) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&x, &y) in a.iter().zip(b) {
        inter += (x && y) as usize;
        union += (x || y) as usize;
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_largest_region_and_those_near_its_size_are_kept() {
        // 6 x 4: a region of 4 (left), one of 2 (top right), a speck of 1 (bottom right)
        #[rustfmt::skip]
        let on = [
            true,  true,  false, false, true,  true,
            true,  true,  false, false, false, false,
            false, false, false, false, false, false,
            false, false, false, false, false, true,
        ];
        let keep = main_regions(&on, 6, 0.5);
        assert_eq!(keep.iter().filter(|&&k| k).count(), 6, "{keep:?}");
        assert!(!keep[23] && keep[4] && keep[0]);
        // diagonal neighbours join
        let diag = [true, false, false, true];
        assert_eq!(main_regions(&diag, 2, 1.0), vec![true, false, false, true]);
        assert!(main_regions(&[false; 4], 2, 0.5).iter().all(|&k| !k));
    }

    #[test]
    fn iou_counts_overlap_over_union() {
        let a = [true, true, false, false];
        let b = [false, true, true, false];
        assert!((iou(&a, &b) - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(iou(&[false; 3], &[false; 3]), 1.0);
        assert_eq!(iou(&a, &a), 1.0);
    }
}
