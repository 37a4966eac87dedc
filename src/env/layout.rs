//! What a picture of an environment needs: the fixed geometry around its descriptor space (the
//! arm's arena, walls and reach; the cup and its catch box). Read-only data for plots, never used
//! by the physics.

/// The fixed geometry of an environment, in the coordinates its plots use.
#[derive(Debug, Clone, PartialEq)]
pub enum Layout {
    /// A planar arm; the descriptor is the end effector `(x, y)`.
    Arm(ArmLayout),
    /// Ball in cup; the descriptor is `target − ball`, so the ball relative to the cup's target
    /// is `−descriptor` (see [`CupLayout::ball_from_descriptor`]).
    BallInCup(CupLayout),
}

/// A planar arm in its arena (metres).
#[derive(Debug, Clone, PartialEq)]
pub struct ArmLayout {
    /// Number of joints.
    pub joints: usize,
    /// The base of the arm.
    pub base: [f64; 2],
    /// Total length of the arm: the end effector stays within this distance of the base.
    pub reach: f64,
    /// The arena `[[x_lo, x_hi], [y_lo, y_hi]]`.
    pub arena: [[f64; 2]; 2],
    /// Wall rectangles `[x1, y1, x2, y2]` (empty without walls).
    pub walls: Vec<[f64; 4]>,
}

/// The cup seen from its target site (metres): everything is relative to the target's centre.
#[derive(Debug, Clone, PartialEq)]
pub struct CupLayout {
    /// The cup's capsules as segment end points.
    pub segments: Vec<[[f64; 3]; 2]>,
    /// Radius of the capsules.
    pub capsule_radius: f64,
    /// The ball is caught when every axis of `|target − ball|` is below this.
    pub catch_half_size: f64,
    /// Radius of the ball.
    pub ball_radius: f64,
    /// Where the string is tied to the cup.
    pub string_anchor: [f64; 3],
    /// Maximum length of the string.
    pub string_length: f64,
    /// The ball at reset.
    pub ball_rest: [f64; 3],
}

impl CupLayout {
    /// The ball relative to the target from a descriptor (or observation) `target − ball`.
    pub fn ball_from_descriptor(&self, bd: &[f64]) -> [f64; 3] {
        [-bd[0], -bd[1], -bd[2]]
    }
}

/// The cup body's capsules in the cup frame (`shared/specs/environments.md`).
const CUP_CAPSULES: [[[f64; 3]; 2]; 20] = [
    [[-0.05, 0.0, 0.0], [-0.05, 0.0, -0.075]],
    [[-0.05, 0.0, -0.075], [-0.025, 0.0, -0.1]],
    [[-0.025, 0.0, -0.1], [0.025, 0.0, -0.1]],
    [[0.025, 0.0, -0.1], [0.05, 0.0, -0.075]],
    [[0.05, 0.0, -0.075], [0.05, 0.0, 0.0]],
    [[0.0, -0.05, 0.0], [0.0, -0.05, -0.075]],
    [[0.0, -0.05, -0.075], [0.0, -0.025, -0.1]],
    [[0.0, -0.025, -0.1], [0.0, 0.025, -0.1]],
    [[0.0, 0.025, -0.1], [0.0, 0.05, -0.075]],
    [[0.0, 0.05, -0.075], [0.0, 0.05, 0.0]],
    [[0.0177, 0.0177, -0.1], [-0.0177, -0.0177, -0.1]],
    [[0.0354, 0.0354, -0.075], [0.0177, 0.0177, -0.1]],
    [[0.0354, 0.0354, 0.0], [0.0354, 0.0354, -0.075]],
    [[-0.0354, -0.0354, -0.075], [-0.0177, -0.0177, -0.1]],
    [[-0.0354, -0.0354, 0.0], [-0.0354, -0.0354, -0.075]],
    [[-0.0177, 0.0177, -0.1], [0.0177, -0.0177, -0.1]],
    [[-0.0354, 0.0354, -0.075], [-0.0177, 0.0177, -0.1]],
    [[-0.0354, 0.0354, 0.0], [-0.0354, 0.0354, -0.075]],
    [[0.0354, -0.0354, -0.075], [0.0177, -0.0177, -0.1]],
    [[0.0354, -0.0354, 0.0], [0.0354, -0.0354, -0.075]],
];
/// The target site's centre in the cup frame.
const CUP_TARGET: [f64; 3] = [0.0, 0.0, -0.05];
/// The string's anchor (the cup site) in the cup frame.
const CUP_SITE: [f64; 3] = [0.0, 0.0, -0.108];
/// The catch test's half size: the target's half size 0.05 minus a capsule radius (the spec's quirk).
const CATCH_HALF_SIZE: f64 = 0.05 - 0.008;
/// Cup and ball bodies at rest, in the world.
const CUP_REST_Z: f64 = 0.6;
const BALL_REST_Z: f64 = 0.2;

fn minus(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// The ball in cup's layout, relative to the cup's target.
pub fn ball_in_cup() -> CupLayout {
    CupLayout {
        segments: CUP_CAPSULES
            .iter()
            .map(|[a, b]| [minus(*a, CUP_TARGET), minus(*b, CUP_TARGET)])
            .collect(),
        capsule_radius: 0.008,
        catch_half_size: CATCH_HALF_SIZE,
        ball_radius: 0.025,
        string_anchor: minus(CUP_SITE, CUP_TARGET),
        string_length: 0.3,
        ball_rest: [0.0, 0.0, BALL_REST_Z - (CUP_REST_Z + CUP_TARGET[2])],
    }
}

/// The layout of an environment known by registry name, for environments that do not give
/// their own through [`super::Env::layout`].
pub fn by_name(name: &str) -> Option<Layout> {
    (name == "ball_in_cup").then(|| Layout::BallInCup(ball_in_cup()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reset observation of ball in cup puts the ball where the layout says it rests.
    #[test]
    fn cup_rest_matches_the_reset_observation() {
        let env = crate::env::make("ball_in_cup").unwrap();
        let mut obs = vec![0.0; env.obs_dim()];
        env.episode().reset(&mut obs);
        let Some(Layout::BallInCup(l)) = env.layout() else {
            panic!("ball in cup has a cup layout");
        };
        let b = l.ball_from_descriptor(&obs);
        for (x, y) in b.iter().zip(l.ball_rest) {
            assert!((x - y).abs() < 1e-12, "{b:?} vs {:?}", l.ball_rest);
        }
        // The string is taut at rest: anchor to ball is the string's length.
        let d = minus(l.string_anchor, l.ball_rest);
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        assert!((len - l.string_length).abs() < 0.01, "{len}");
    }

    #[test]
    fn arm_layout_and_body_points() {
        let env = crate::env::make("redundant_arm").unwrap();
        let Some(Layout::Arm(l)) = env.layout() else {
            panic!("the arm has an arm layout");
        };
        assert_eq!((l.joints, l.walls.len(), l.reach), (20, 4, 1.0));
        let mut obs = vec![0.0; env.obs_dim()];
        env.episode().reset(&mut obs);
        let pts = env.body_points(&obs);
        assert_eq!(pts.len(), 21);
        assert_eq!(pts[0], l.base);
        let ee = pts[20];
        assert!((ee[0] - obs[20]).abs() < 1e-12 && (ee[1] - obs[21]).abs() < 1e-12);
        let nw = crate::env::make("redundant_arm_no_walls").unwrap();
        assert!(matches!(nw.layout(), Some(Layout::Arm(l)) if l.walls.is_empty()));
        assert!(
            crate::env::make("ball_in_cup")
                .unwrap()
                .body_points(&[0.0; 6])
                .is_empty()
        );
    }
}
