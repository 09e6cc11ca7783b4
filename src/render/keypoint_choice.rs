//! `robot init`: the keypoints of a robot chosen from its URDF and meshes (issue 38 item 1).
//!
//! Lifting needs every joint's angle observable from 2D points, so each revolute joint's
//! child link gets a point off the joint's axis (a point on the axis does not move when the
//! joint turns); link origins on the chain join them. A point must show in most views, so
//! each candidate's visibility is measured by casting rays through the posed meshes from
//! cameras all around the arm. And a point must not have a look-alike: where a half turn
//! about one of its link frame's axes, or a mirror in one of its planes, maps the surface
//! around the point onto the arm's surface elsewhere (the other cap of a joint, the other
//! side of a hand), an image cannot tell the two apart (the Panda's kp07 and kp13), so such
//! points are left out while any other will do, and recorded with their twin when none
//! will. Metric keypoints are the link origins, as DREAM's are.

use super::geometry::RobotGeometry;
use crate::robot::{Chain, JointKind};
use glam::{DAffine3, DMat3, DVec3};

/// How the choice is measured.
#[derive(Debug, Clone)]
pub struct ChoiceOptions {
    /// Joint configurations (the chain's probe configurations) and view directions per
    /// configuration that visibility is averaged over.
    pub configurations: usize,
    pub views: usize,
    /// Camera distance from the arm's centre, metres.
    pub distance: f64,
    /// A point counts as off the axis from this far, metres.
    pub min_lever: f64,
    /// Lever at which a point's score stops growing, metres.
    pub full_lever: f64,
    /// Mesh vertices tried as candidates per link, at most (evenly spread).
    pub candidates: usize,
    /// Triangles of the simplified arm that rays are cast against.
    pub occluder_triangles: usize,
}

impl Default for ChoiceOptions {
    fn default() -> Self {
        ChoiceOptions { configurations: 8, views: 48, distance: 2.0, min_lever: 0.03, full_lever: 0.08, candidates: 160, occluder_triangles: 3000 }
    }
}

/// One chosen point.
#[derive(Debug, Clone)]
pub struct ChosenPoint {
    pub name: String,
    pub link: usize,
    /// In the link frame, metres.
    pub offset: DVec3,
    /// Share of (configuration, view) pairs from which the point is not hidden.
    pub visibility: f64,
    /// Distance from the axis of the joint it observes, metres (0 for an origin).
    pub lever: f64,
    /// The look-alike's offset on the same link, when no candidate was free of one.
    pub twin: Option<DVec3>,
    /// An earlier point that is the same point in space (a child origin at its parent's).
    pub same_as: Option<String>,
    /// Why this point, in words.
    pub why: String,
}

/// What `robot init` chose.
#[derive(Debug, Clone)]
pub struct KeypointChoice {
    pub lifting: Vec<ChosenPoint>,
    pub metric: Vec<ChosenPoint>,
    /// What was left out, and why.
    pub notes: Vec<String>,
}

/// A symmetry of a link frame: a half turn about an axis or a mirror in a plane.
#[derive(Debug, Clone, Copy)]
struct Symmetry {
    name: &'static str,
    m: DMat3,
}

fn symmetries() -> [Symmetry; 6] {
    let d = |x: f64, y: f64, z: f64| DMat3::from_diagonal(DVec3::new(x, y, z));
    [
        Symmetry { name: "a half turn about x", m: d(1.0, -1.0, -1.0) },
        Symmetry { name: "a half turn about y", m: d(-1.0, 1.0, -1.0) },
        Symmetry { name: "a half turn about z", m: d(-1.0, -1.0, 1.0) },
        Symmetry { name: "the mirror in the yz plane", m: d(-1.0, 1.0, 1.0) },
        Symmetry { name: "the mirror in the zx plane", m: d(1.0, -1.0, 1.0) },
        Symmetry { name: "the mirror in the xy plane", m: d(1.0, 1.0, -1.0) },
    ]
}

/// The rigid body that moves with link `l`: it and the links fixed to it (a flange, a
/// hand), each with its pose in `l`'s frame.
fn body(chain: &Chain, l: usize) -> Vec<(usize, DAffine3)> {
    let mut out = vec![(l, DAffine3::IDENTITY)];
    let mut i = 0;
    while i < out.len() {
        let (m, t) = out[i];
        for j in chain.joints.iter().filter(|j| j.parent == m && j.kind == JointKind::Fixed) {
            out.push((j.child, t * j.origin));
        }
        i += 1;
    }
    out
}

/// Vertices of link `l`'s body ([`body`]) in `l`'s frame, every k-th so that at most `max`
/// come back.
fn link_vertices(geo: &RobotGeometry, chain: &Chain, l: usize, max: usize) -> Vec<DVec3> {
    let parts = body(chain, l);
    let all: Vec<DVec3> = geo
        .mesh
        .vertices
        .iter()
        .filter_map(|v| parts.iter().find(|(m, _)| *m == v.slot as usize).map(|(_, t)| t.transform_point3(DVec3::new(v.pos[0] as f64, v.pos[1] as f64, v.pos[2] as f64))))
        .collect();
    let step = all.len().div_ceil(max.max(1)).max(1);
    all.into_iter().step_by(step).collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn nearest(p: DVec3, pts: &[DVec3]) -> f64 {
    pts.iter().map(|q| (*q - p).length_squared()).fold(f64::INFINITY, f64::min).sqrt()
}

/// The symmetries of link `l`'s mesh: those that map its vertices onto its surface within
/// `max(2 mm, 2 % of its extent)` (the median vertex's distance).
fn link_symmetries(geo: &RobotGeometry, chain: &Chain, l: usize) -> Vec<Symmetry> {
    let probe = link_vertices(geo, chain, l, 300);
    let dense = link_vertices(geo, chain, l, 6000);
    if probe.len() < 4 {
        return Vec::new();
    }
    let (lo, hi) = dense.iter().fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
    let tol = (0.02 * (hi - lo).max_element()).max(0.002);
    symmetries()
        .into_iter()
        .filter(|s| median(probe.iter().map(|p| nearest(s.m * *p, &dense)).collect()) < tol)
        .collect()
}

/// Radius of the neighbourhood whose shape decides a look-alike, metres: about what a
/// detector's receptive field sees of a joint housing.
const LOOK_RADIUS: f64 = 0.04;
/// Distance within which the mapped neighbourhood must lie on the mesh, metres (median).
const LOOK_TOL: f64 = 0.004;

/// The look-alike of `p` (a point of a body, in its frame): the first symmetry S of the
/// frame under which the body's surface around p, mapped by S, lies on its surface around
/// S p, with S p at least 2 cm from p. Local, not global: the two caps of one joint look
/// alike though the links they join do not (the Panda's kp07 and kp13).
fn look_alike(p: DVec3, dense: &[DVec3]) -> Option<(&'static str, DVec3)> {
    let near: Vec<DVec3> = dense.iter().copied().filter(|v| (*v - p).length() < LOOK_RADIUS).collect();
    if near.len() < 8 {
        return None;
    }
    symmetries().into_iter().find_map(|s| {
        let q = s.m * p;
        if (q - p).length() < 0.02 {
            return None;
        }
        let there: Vec<DVec3> = dense.iter().copied().filter(|v| (*v - q).length() < LOOK_RADIUS + 0.01).collect();
        if there.is_empty() {
            return None;
        }
        (median(near.iter().map(|v| nearest(s.m * *v, &there)).collect()) < LOOK_TOL).then_some((s.name, q))
    })
}

/// The surface a look-alike of a point of link `l` may lie on, in `l`'s frame: its body
/// and the body of the link it hangs from (the other half of a joint's housing), at the
/// chain's rest configuration.
fn surroundings(geo: &RobotGeometry, chain: &Chain, l: usize) -> Vec<DVec3> {
    let mut out = link_vertices(geo, chain, l, 20000);
    if let Some(j) = chain.parent_joint[l] {
        let rest: Vec<f64> = chain.dofs.iter().map(|&d| chain.joints[d].rest()).collect();
        let t = chain.fk(&rest);
        let to_l = t[l].inverse() * t[chain.joints[j].parent];
        out.extend(link_vertices(geo, chain, chain.joints[j].parent, 20000).into_iter().map(|p| to_l.transform_point3(p)));
    }
    out
}

/// Every triangle of the arm at configuration `q`, in the base frame, with its link.
fn posed_triangles(geo: &RobotGeometry, chain: &Chain, q: &[f64]) -> Vec<([DVec3; 3], usize)> {
    let links = chain.fk(q);
    let v: Vec<DVec3> = geo.mesh.vertices.iter().map(|v| links[v.slot as usize].transform_point3(DVec3::new(v.pos[0] as f64, v.pos[1] as f64, v.pos[2] as f64))).collect();
    geo.mesh.indices.chunks_exact(3).map(|t| ([v[t[0] as usize], v[t[1] as usize], v[t[2] as usize]], geo.mesh.vertices[t[0] as usize].slot as usize)).collect()
}

/// Distance along the unit ray (o, d) to triangle t, Moller-Trumbore; None on a miss.
fn ray_hit(o: DVec3, d: DVec3, t: &[DVec3; 3]) -> Option<f64> {
    let (e1, e2) = (t[1] - t[0], t[2] - t[0]);
    let p = d.cross(e2);
    let det = e1.dot(p);
    if det.abs() < 1e-12 {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - t[0];
    let u = s.dot(p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let qv = s.cross(e1);
    let v = d.dot(qv) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let dist = e2.dot(qv) * inv;
    (dist > 0.0).then_some(dist)
}

/// Evenly spread unit directions (a Fibonacci sphere).
fn directions(n: usize) -> Vec<DVec3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let a = golden * i as f64;
            DVec3::new(r * a.cos(), r * a.sin(), z)
        })
        .collect()
}

/// Visibility of each (link, offset) candidate: the share of (configuration, view) pairs
/// whose ray from the camera meets nothing before it but its own link's body (a point
/// inside a housing shows as the housing around it, as a link origin does in DREAM's
/// labels; 4 mm of slack for a point on the surface).
/// The occluders are `occluders` (the arm simplified); the arm's centre, which the cameras
/// look at, is the mean of its link origins.
fn visibility(occluders: &RobotGeometry, chain: &Chain, points: &[(usize, DVec3)], o: &ChoiceOptions) -> Vec<f64> {
    use rayon::prelude::*;
    let dirs = directions(o.views);
    let configs = chain.probe_configurations(o.configurations);
    let own: Vec<Vec<usize>> = points.iter().map(|(l, _)| body(chain, *l).into_iter().map(|(m, _)| m).collect()).collect();
    let seen: Vec<usize> = configs
        .par_iter()
        .flat_map_iter(|q| {
            let tris = posed_triangles(occluders, chain, q);
            let links = chain.fk(q);
            let world: Vec<DVec3> = points.iter().map(|(l, p)| links[*l].transform_point3(*p)).collect();
            let centre = links.iter().map(|t| t.translation).sum::<DVec3>() / links.len().max(1) as f64;
            dirs.iter()
                .map(|d| {
                    let cam = centre + *d * o.distance;
                    world
                        .iter()
                        .zip(&own)
                        .map(|(p, own)| {
                            let to = *p - cam;
                            let (len, dir) = (to.length(), to.normalize());
                            let first = tris.iter().filter_map(|(t, l)| ray_hit(cam, dir, t).filter(|&h| h < len - 0.004).map(|h| (h, *l))).min_by(|a, b| a.0.total_cmp(&b.0));
                            usize::from(first.is_none_or(|(_, l)| own.contains(&l)))
                        })
                        .collect::<Vec<_>>()
                })
                .collect::<Vec<_>>()
        })
        .reduce(|| vec![0; points.len()], |a, b| a.iter().zip(&b).map(|(x, y)| x + y).collect());
    let total = (configs.len() * dirs.len()).max(1) as f64;
    seen.into_iter().map(|s| s as f64 / total).collect()
}

/// The arm's links: all but those behind a mimic joint or behind a prismatic joint with no
/// movable joint further out (a gripper's fingers), which would only add the opening of a
/// gripper to what the networks estimate. A prismatic joint that carries more (a rail under
/// the arm) stays.
fn arm_links(chain: &Chain) -> Vec<bool> {
    let n = chain.links.len();
    let mut carries_movable = vec![false; n];
    for j in chain.joints.iter().rev() {
        if j.is_movable() || carries_movable[j.child] {
            carries_movable[j.parent] = true;
        }
    }
    let mut arm = vec![true; n];
    for j in &chain.joints {
        let finger = j.mimic.is_some() || (j.kind == JointKind::Prismatic && !carries_movable[j.child]);
        arm[j.child] = arm[j.parent] && !finger;
    }
    arm
}

/// The joints a point must observe: revolute or continuous, on the arm (`arm_links`, which
/// leaves mimic joints out).
fn turning(chain: &Chain, arm: &[bool]) -> Vec<usize> {
    (0..chain.joints.len()).filter(|&j| matches!(chain.joints[j].kind, JointKind::Revolute | JointKind::Continuous) && arm[chain.joints[j].child]).collect()
}

/// The candidate points of link `l`'s body that `keep` admits, each measured: its
/// visibility and its look-alike.
struct Candidates {
    pts: Vec<DVec3>,
    vis: Vec<f64>,
    twins: Vec<Option<(&'static str, DVec3)>>,
}

impl Candidates {
    fn measure(geo: &RobotGeometry, occluders: &RobotGeometry, chain: &Chain, l: usize, o: &ChoiceOptions, keep: impl Fn(DVec3) -> bool) -> Candidates {
        let pts: Vec<DVec3> = link_vertices(geo, chain, l, o.candidates).into_iter().filter(|p| keep(*p)).collect();
        if pts.is_empty() {
            return Candidates { pts, vis: Vec::new(), twins: Vec::new() };
        }
        let dense = surroundings(geo, chain, l);
        let twins = pts.iter().map(|p| look_alike(*p, &dense)).collect();
        let vis = visibility(occluders, chain, &pts.iter().map(|p| (l, *p)).collect::<Vec<_>>(), o);
        Candidates { pts, vis, twins }
    }

    /// Those free of a look-alike.
    fn free(&self) -> Vec<usize> {
        (0..self.pts.len()).filter(|&i| self.twins[i].is_none()).collect()
    }

    /// The highest `score` among `pool`, leaving out `except`.
    fn best(&self, pool: &[usize], except: Option<usize>, score: impl Fn(usize) -> f64) -> usize {
        pool.iter().copied().filter(|&i| Some(i) != except).max_by(|&a, &b| score(a).total_cmp(&score(b))).expect("a candidate in the pool")
    }
}

/// Distance of `p` (child frame) from joint `j`'s axis, which passes through the child
/// frame's origin along `axis`.
fn lever(chain: &Chain, j: usize, p: DVec3) -> f64 {
    let a = chain.joints[j].axis;
    (p - a * p.dot(a)).length()
}

/// Chooses lifting and metric keypoints for `chain` with meshes `geo`.
pub fn choose_keypoints(chain: &Chain, geo: &RobotGeometry, o: &ChoiceOptions) -> KeypointChoice {
    let occluders = geo.simplified(o.occluder_triangles);
    let links_q: Vec<Vec<DAffine3>> = chain.probe_configurations(4).iter().map(|q| chain.fk(q)).collect();
    let same_place = |a: (usize, DVec3), b: (usize, DVec3)| links_q.iter().all(|t| (t[a.0].transform_point3(a.1) - t[b.0].transform_point3(b.1)).length() < 1e-6);
    // metric: the root and every link hung from a movable joint or carrying a visual, by
    // its origin; one that always sits where an earlier one does is its alias
    let mut metric: Vec<ChosenPoint> = Vec::new();
    let mut notes = Vec::new();
    let arm = arm_links(chain);
    let mut link_order = vec![chain.root];
    link_order.extend(chain.joints.iter().filter(|j| arm[j.child] && (j.is_movable() || geo.has_visual[j.child])).map(|j| j.child));
    for j in chain.joints.iter().filter(|j| !arm[j.child] && arm[j.parent]) {
        notes.push(format!("link {} and what hangs from it are left out: joint {:?} is {} (a gripper's finger, not the arm)", chain.links[j.child], j.name, if j.mimic.is_some() { "a mimic joint" } else { "a prismatic joint that carries nothing movable" }));
    }
    for &l in &link_order {
        let same_as = metric.iter().find(|m| same_place((m.link, DVec3::ZERO), (l, DVec3::ZERO))).map(|m| m.name.clone());
        let why = match &same_as {
            Some(n) => format!("the origin of {}, where {n} is", chain.links[l]),
            None => format!("the origin of {}", chain.links[l]),
        };
        metric.push(ChosenPoint { name: chain.links[l].clone(), link: l, offset: DVec3::ZERO, visibility: f64::NAN, lever: 0.0, twin: None, same_as, why });
    }
    let origin_vis = visibility(&occluders, chain, &metric.iter().map(|m| (m.link, DVec3::ZERO)).collect::<Vec<_>>(), o);
    metric.iter_mut().zip(origin_vis).for_each(|(m, v)| m.visibility = v);
    // lifting: the distinct origins, then per turning joint the best point off its axis
    let mut lifting: Vec<ChosenPoint> = Vec::new();
    let name = |lifting: &Vec<ChosenPoint>| format!("kp{:02}", lifting.len());
    for m in metric.iter().filter(|m| m.same_as.is_none()) {
        let n = name(&lifting);
        lifting.push(ChosenPoint { name: n, same_as: Some(m.name.clone()), why: format!("{} (on the chain)", m.why), ..m.clone() });
    }
    // the root's pose comes from its own points (Kabsch in the IK): two more of them, spread
    // so that with its origin they span a plane
    let root = chain.root;
    let c = Candidates::measure(geo, &occluders, chain, root, o, |p| p.length() >= o.min_lever);
    if c.pts.len() >= 2 {
        let free = c.free();
        let all_free = free.len() >= 2;
        let pool: Vec<usize> = if all_free { free } else { (0..c.pts.len()).collect() };
        let first = c.best(&pool, None, |i| c.vis[i] * (c.pts[i].length() / o.full_lever).min(1.0));
        let spread = |i: usize| c.pts[i].cross(c.pts[first]).length() / c.pts[first].length().max(1e-9);
        let second = c.best(&pool, Some(first), |i| c.vis[i] * (spread(i) / o.full_lever).min(1.0));
        for (i, what) in [(first, "the farthest from its origin"), (second, "the farthest from the line through its origin and the first")] {
            let n = name(&lifting);
            let twin = if all_free { None } else { c.twins[i] };
            lifting.push(ChosenPoint {
                name: n,
                link: root,
                offset: c.pts[i],
                visibility: c.vis[i],
                lever: c.pts[i].length(),
                twin: twin.map(|(_, q)| q),
                same_as: None,
                why: format!(
                    "the root {}'s pose (with its origin, three points that span a plane): of {} points, {what} among those visible from most views (here {:.0} %){}",
                    chain.links[root],
                    c.pts.len(),
                    100.0 * c.vis[i],
                    if twin.is_some() { "; no two free of a look-alike, so its twin is recorded" } else { ", free of a look-alike" }
                ),
            });
        }
    } else {
        notes.push(format!("the root {} has fewer than two mesh points {:.0} mm from its origin: its pose rests on the points further out", chain.links[root], o.min_lever * 1e3));
    }
    for j in turning(chain, &arm) {
        let l = chain.joints[j].child;
        let c = Candidates::measure(geo, &occluders, chain, l, o, |p| lever(chain, j, p) >= o.min_lever);
        if c.pts.is_empty() {
            notes.push(format!("joint {:?}: link {} has no mesh point {:.0} mm off the axis; its angle is seen only through the links further out", chain.joints[j].name, chain.links[l], o.min_lever * 1e3));
            continue;
        }
        let n = name(&lifting);
        let free = c.free();
        let nfree = free.len();
        let pool: Vec<usize> = if free.is_empty() { (0..c.pts.len()).collect() } else { free };
        let best = c.best(&pool, None, |i| c.vis[i] * (lever(chain, j, c.pts[i]) / o.full_lever).min(1.0));
        let p = c.pts[best];
        let twin = if nfree == 0 { c.twins[best] } else { None };
        let syms = link_symmetries(geo, chain, l);
        let sym_words = if syms.is_empty() { "no symmetry of its mesh".to_string() } else { syms.iter().map(|s| s.name).collect::<Vec<_>>().join(", ") };
        let why = format!(
            "joint {:?}: the best of {} points of {} at least {:.0} mm off the axis (visible from {:.0} % of views, {:.0} mm off the axis); the body's whole-mesh symmetries: {sym_words}; {}",
            chain.joints[j].name,
            c.pts.len(),
            chain.links[l],
            o.min_lever * 1e3,
            100.0 * c.vis[best],
            lever(chain, j, p) * 1e3,
            match twin {
                Some((s, _)) => format!("every candidate has a look-alike, so its twin under {s} is recorded"),
                None => format!("{} of {} candidates left out for a look-alike", c.pts.len() - nfree, c.pts.len()),
            }
        );
        lifting.push(ChosenPoint { name: n, link: l, offset: p, visibility: c.vis[best], lever: lever(chain, j, p), twin: twin.map(|(_, q)| q), same_as: None, why });
    }
    KeypointChoice { lifting, metric, notes }
}

/// How a given point fares by the measures the choice uses (for comparing a hand-made
/// set): its visibility, its distance from the axis of the joint that turns its link, and
/// its look-alike under a symmetry of the link's mesh, if any.
#[derive(Debug, Clone)]
pub struct PointAssessment {
    pub visibility: f64,
    pub lever: Option<f64>,
    pub twin: Option<(&'static str, DVec3)>,
}

pub fn assess_points(chain: &Chain, geo: &RobotGeometry, points: &[(usize, DVec3)], o: &ChoiceOptions) -> Vec<PointAssessment> {
    let vis = visibility(&geo.simplified(o.occluder_triangles), chain, points, o);
    points
        .iter()
        .zip(vis)
        .map(|(&(l, p), visibility)| {
            let lever = chain.parent_joint[l].filter(|&j| matches!(chain.joints[j].kind, JointKind::Revolute | JointKind::Continuous)).map(|j| lever(chain, j, p));
            let twin = look_alike(p, &surroundings(geo, chain, l));
            PointAssessment { visibility, lever, twin }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rays_hit_a_triangle_in_front_and_miss_beside_it() {
        let t = [DVec3::new(-1.0, -1.0, 2.0), DVec3::new(1.0, -1.0, 2.0), DVec3::new(0.0, 1.0, 2.0)];
        assert!((ray_hit(DVec3::ZERO, DVec3::Z, &t).unwrap() - 2.0).abs() < 1e-12);
        assert!(ray_hit(DVec3::ZERO, -DVec3::Z, &t).is_none());
        assert!(ray_hit(DVec3::new(3.0, 0.0, 0.0), DVec3::Z, &t).is_none());
    }

    #[test]
    fn directions_cover_the_sphere_evenly() {
        let d = directions(200);
        assert!(d.iter().all(|v| (v.length() - 1.0).abs() < 1e-12));
        let mean = d.iter().copied().sum::<DVec3>() / 200.0;
        assert!(mean.length() < 0.02, "{mean}");
    }
}
