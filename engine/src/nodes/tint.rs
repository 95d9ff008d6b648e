//! Node colours (`render --nodes N --node-colours`): each render node draws
//! its cells with the transfer function's colours replaced by its own
//! hue, shaded by the colour's luminance; opacity is untouched, so the
//! picture is the partition itself, composited as any frame is.

use flexblock_raytrace::TransferFunction;

/// Hues, one per node (repeated past eight).
const PALETTE: [[f32; 3]; 8] = [
    [0.90, 0.25, 0.20],
    [0.20, 0.55, 0.95],
    [0.30, 0.80, 0.30],
    [0.95, 0.75, 0.15],
    [0.70, 0.35, 0.90],
    [0.15, 0.80, 0.80],
    [0.95, 0.50, 0.70],
    [0.60, 0.60, 0.60],
];

/// `tf` in node `node`'s colour.
pub fn tinted(tf: &TransferFunction, node: u32) -> TransferFunction {
    let hue = PALETTE[node as usize % PALETTE.len()];
    let mut out = tf.clone();
    for p in &mut out.points {
        let [r, g, b, _] = p.rgba;
        let l = 0.2126 * r + 0.7152 * g + 0.0722 * b;
        let k = 0.35 + 0.65 * l.clamp(0.0, 1.0);
        for (c, h) in p.rgba.iter_mut().zip(hue) {
            *c = (h * k).clamp(0.0, 1.0);
        }
    }
    out.name = format!("{} (node {node})", tf.name);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tints_keep_opacity_and_differ_between_nodes() {
        let tf = TransferFunction::preset("default", 0.0, 255.0).expect("tf");
        let (a, b) = (tinted(&tf, 0), tinted(&tf, 1));
        for ((p, q), o) in a.points.iter().zip(&b.points).zip(&tf.points) {
            assert_eq!((p.value, p.rgba[3]), (o.value, o.rgba[3]));
            assert_eq!(q.rgba[3], o.rgba[3]);
        }
        assert_ne!(a.points[3].rgba, b.points[3].rgba);
        assert!(a.validate().is_ok() && b.validate().is_ok());
    }
}
