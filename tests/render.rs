//! The robot renderer: geometry loading, the projection convention against
//! `Intrinsics::project`, exact labels on sampled Panda views, determinism. GPU tests skip
//! when no adapter exists unless ROBOKEYGEN_REQUIRE_GPU=1.

use glam::{DAffine3, DVec3};
use rand::SeedableRng;
use robokeygen::camera::Intrinsics;
use robokeygen::data::synth::{sample_view, CameraRig, IntrinsicsSource};
use robokeygen::render::{pixel_of, Background, Frame, Look, Prop, PropShape, Renderer, RobotGeometry, Scene};
use robokeygen::robot::{PackageMap, RobotModel};
use std::sync::{Arc, OnceLock};

fn panda() -> RobotModel {
    RobotModel::load(&RobotModel::builtin_panda_dir(), &PackageMap::default()).unwrap()
}

fn renderer() -> Option<&'static Renderer> {
    static R: OnceLock<Option<Renderer>> = OnceLock::new();
    R.get_or_init(|| {
        let ctx = robokeygen::gpu::context_or_skip("render").unwrap()?;
        Some(Renderer::with_context(Arc::new(ctx), &panda()).unwrap())
    })
    .as_ref()
}

/// Half of the xbox62 preset: small images keep lavapipe quick.
const SMALL: Intrinsics = Intrinsics { fx: 262.5, fy: 262.5, cx: 160.0, cy: 120.0, width: 320, height: 240 };

#[test]
fn panda_geometry_loads_with_file_colours_and_adjacency() {
    let robot = panda();
    let g = RobotGeometry::load(&robot).unwrap();
    let tris = g.mesh.triangles();
    assert!((120_000..150_000).contains(&tris), "Panda visual triangles: {tris}, expected about 134k");
    assert!(g.mesh.indices.iter().all(|&i| (i as usize) < g.mesh.vertices.len()));
    // the DAE files carry several diffuse colours (white shell, black joints)
    let mut colours: Vec<[u32; 3]> = g.mesh.vertices.iter().map(|v| v.color.map(|c| (c * 100.0) as u32)).collect();
    colours.sort();
    colours.dedup();
    assert!(colours.len() >= 2, "only colours {colours:?}");
    let c = &robot.chain;
    let l = |n: &str| c.link_index(n).unwrap();
    // link8 has no visual: link7 touches the hand through it
    assert!(g.neighbours[l("panda_link7")].contains(&l("panda_hand")), "{:?}", g.neighbours[l("panda_link7")]);
    assert!(g.neighbours[l("panda_link4")].contains(&l("panda_link3")) && g.neighbours[l("panda_link4")].contains(&l("panda_link5")));
    assert!(!g.neighbours[l("panda_link4")].contains(&l("panda_link6")));
    assert!(g.mesh.vertices.iter().all(|v| v.normal.iter().all(|x| x.is_finite())));
}

/// A box whose front face (z = 1) starts at pixel column 40.3 and row 30.6, off-centre
/// principal point: pixel 40's centre (0.3 px left of the edge) is empty, pixel 41 covered,
/// as `Intrinsics::project` with pixel i's centre at i says.
#[test]
fn projection_matches_intrinsics_project() {
    let Some(r) = renderer() else { return };
    let k = Intrinsics { fx: 150.0, fy: 140.0, cx: 70.3, cy: 55.7, width: 160, height: 120 };
    let (u0, v0) = (40.3, 30.6);
    let (x0, y0) = ((u0 - k.cx) / k.fx, (v0 - k.cy) / k.fy);
    let size = DVec3::new(5.0, 5.0, 0.2);
    let pose = DAffine3::from_translation(DVec3::new(x0 + size.x / 2.0, y0 + size.y / 2.0, 1.0 + size.z / 2.0));
    // the robot behind the camera: only the box is drawn
    let mut scene = Scene::new(k, DAffine3::from_translation(DVec3::new(0.0, 0.0, -10.0)), vec![0.0; 7]);
    let matte = Look { specular: 0.0, ..Look::default() };
    scene.props.push(Prop { shape: PropShape::Box { size }, pose, color: [1.0, 0.0, 0.0], look: matte, in_mask: false });
    scene.background = Background::Solid([0, 0, 255]);
    let f = r.render(&scene).unwrap();
    assert!(f.mask.iter().all(|&m| m == 0), "the robot is behind the camera; props are not in the mask");
    let corner = k.project(DVec3::new(x0, y0, 1.0));
    assert!((corner.x - u0).abs() < 1e-9 && (corner.y - v0).abs() < 1e-9);
    for y in [60u32, 100] {
        assert_eq!(f.depth_at(40, y), Some(0.0), "row {y}: pixel 40 is left of the edge");
        let d = f.depth_at(41, y).unwrap();
        assert!((d - 1.0).abs() < 1e-5, "row {y}: pixel 41 depth {d}, expected the face at 1 m");
    }
    for x in [60u32, 150] {
        assert_eq!(f.depth_at(x, 30), Some(0.0), "column {x}: row 30 is above the edge");
        assert!((f.depth_at(x, 31).unwrap() - 1.0).abs() < 1e-5);
    }
    // colour: red face, blue background, a blend on the edge column's neighbours only
    assert_eq!(f.rgb.get_pixel(10, 10).0, [0, 0, 255]);
    let face = f.rgb.get_pixel(100, 100).0;
    assert!(face[0] > 50 && face[1] == 0 && face[2] == 0, "face colour {face:?}");
}

fn small_rig() -> CameraRig {
    CameraRig { intrinsics: IntrinsicsSource::Fixed(SMALL), ..CameraRig::default() }
}

/// Some pixel within `r` of (x, y) shows one of `links`.
fn near_links(f: &Frame, x: u32, y: u32, r: i64, links: &[usize]) -> bool {
    for dy in -r..=r {
        for dx in -r..=r {
            let (xx, yy) = (x as i64 + dx, y as i64 + dy);
            if xx < 0 || yy < 0 {
                continue;
            }
            if f.link_at(xx as u32, yy as u32).is_some_and(|l| links.contains(&l)) {
                return true;
            }
        }
    }
    false
}

#[test]
fn labels_are_exact_on_sampled_panda_views() {
    let Some(r) = renderer() else { return };
    let robot = panda();
    let rig = small_rig();
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let mut occluded = 0;
    let (mut visible, mut total) = (0, 0);
    for view_i in 0..8 {
        let v = sample_view(&robot, &rig, &mut rng).unwrap();
        let f = r.render(&Scene::new(v.intrinsics, v.t_cam_base, v.q.clone())).unwrap();
        let robot_px = f.mask.iter().filter(|&&m| m != 0).count();
        assert!(robot_px > 200, "view {view_i}: only {robot_px} robot pixels");
        // mask and depth agree: robot pixels have depth, background has none
        for (m, d) in f.mask.iter().zip(&f.depth) {
            assert_eq!(*m != 0, *d > 0.0, "view {view_i}: mask {m} with depth {d}");
        }
        for (i, (kp, mp)) in f.keypoints.iter().zip(&robot.keypoints.points).enumerate() {
            total += 1;
            assert!((kp.point_cam - v.points_cam[i]).length() < 1e-12);
            assert!((kp.uv - v.uv[i]).length() < 1e-9, "view {view_i} kp {i}: uv {:?} vs {:?}", kp.uv, v.uv[i]);
            assert!(kp.in_image, "sample_view keeps every keypoint in the image");
            if !kp.visible() {
                occluded += 1;
                // occluded: something nearer than the keypoint covers its pixel
                let (x, y) = pixel_of(kp.uv, f.width, f.height).unwrap();
                let d = f.depth_at(x, y).unwrap() as f64;
                assert!(d > 0.0 && d < kp.point_cam.z - 0.01, "view {view_i}: occluded keypoint {:?} with surface depth {d}, z {}", mp.names[0], kp.point_cam.z);
                continue;
            }
            visible += 1;
            let (x, y) = pixel_of(kp.uv, f.width, f.height).unwrap();
            let mut ok = r.geometry().neighbours[mp.link].clone();
            ok.push(mp.link);
            // kp08 floats 1-2 cm outside link4's visual mesh (measured: 3-5 px misses at
            // 1-2.7 m); it gets 3 cm of slack, every other keypoint 2 px
            let slack = if mp.names[0] == "kp08" { 2 + (v.intrinsics.fx * 0.03 / kp.point_cam.z).ceil() as i64 } else { 2 };
            assert!(near_links(&f, x, y, slack, &ok), "view {view_i}: visible keypoint {:?} at ({x}, {y}) on link {} is not on its own or an adjacent link's mask (surface {:?}, depth {:?}, z {})", mp.names[0], robot.chain.links[mp.link], kp.surface_link, f.depth_at(x, y), kp.point_cam.z);
            let d = f.depth_at(x, y).unwrap() as f64;
            if d > 0.0 {
                assert!(kp.point_cam.z - d < 0.10 + 1e-6, "view {view_i}: keypoint {:?} depth {} but surface at {d}", mp.names[0], kp.point_cam.z);
            }
        }
    }
    assert!(visible * 2 > total, "only {visible} of {total} keypoints visible");
    assert!(occluded > 0, "no keypoint self-occluded in 8 views: the occlusion test is not exercised");
}

#[test]
fn same_scene_gives_the_same_bytes() {
    let Some(r) = renderer() else { return };
    let robot = panda();
    let mut rng = rand::rngs::StdRng::seed_from_u64(9);
    let v = sample_view(&robot, &small_rig(), &mut rng).unwrap();
    let mut scene = Scene::new(v.intrinsics, v.t_cam_base, v.q.clone());
    scene.props.push(Prop { shape: PropShape::Sphere { radius: 0.1 }, pose: DAffine3::from_translation(v.points_cam[8]), color: [0.2, 0.8, 0.2], look: Look::default(), in_mask: false });
    let a = r.render(&scene).unwrap();
    let b = r.render(&scene).unwrap();
    assert!(a == b, "two renders of one scene differ");
    // and a render at another size in between does not disturb the next one
    let mut other = scene.clone();
    other.intrinsics = Intrinsics { width: 100, height: 80, ..SMALL };
    r.render(&other).unwrap();
    assert!(r.render(&scene).unwrap() == a);
    // without MSAA: the same labels, and colour only differs on edges
    let mut fast = Renderer::with_geometry(r.context().clone(), &robot, r.geometry().clone()).unwrap();
    fast.msaa = false;
    let c = fast.render(&scene).unwrap();
    assert!(c.mask == a.mask && c.depth == a.depth && c.keypoints == a.keypoints);
    let differ = c.rgb.pixels().zip(a.rgb.pixels()).filter(|(p, q)| p != q).count();
    assert!(differ > 0 && differ < a.mask.iter().filter(|&&m| m != 0).count(), "{differ} pixels differ");
    // back faces culled: the Panda's meshes are closed and wound alike, so the robot looks
    // the same (a few pixels where a mesh is open) and the sphere prop is still drawn
    let mut culled = Renderer::with_geometry(r.context().clone(), &robot, r.geometry().clone()).unwrap();
    (culled.msaa, culled.cull_back_faces) = (false, true);
    let d = culled.render(&scene).unwrap();
    let robot_px = c.mask.iter().filter(|&&m| m != 0).count();
    let changed = d.mask.iter().zip(&c.mask).filter(|(x, y)| x != y).count();
    assert!(changed * 500 <= robot_px, "culling changed {changed} of {robot_px} mask pixels");
    assert_eq!(d.keypoints, c.keypoints, "culling changed keypoint labels");
    let prop_px = |f: &robokeygen::render::Frame| f.depth.iter().zip(&f.mask).filter(|(z, m)| **z > 0.0 && **m == 0).count();
    assert!(prop_px(&d) > 0 && prop_px(&d) == prop_px(&c), "the prop's pixels: {} culled, {} not", prop_px(&d), prop_px(&c));
}

#[test]
fn bad_scenes_are_errors() {
    let Some(r) = renderer() else { return };
    let mut s = Scene::new(SMALL, DAffine3::IDENTITY, vec![0.0; 6]);
    assert!(format!("{:#}", r.render(&s).unwrap_err()).contains("DOF"));
    s.q = vec![f64::NAN; 7];
    assert!(r.render(&s).is_err());
    s.q = vec![0.0; 7];
    s.background = Background::Image(image::RgbImage::new(10, 10));
    assert!(format!("{:#}", r.render(&s).unwrap_err()).contains("background"));
}

#[test]
fn randomisation_is_seeded_and_covers_every_pattern() {
    use robokeygen::render::randomise::{apply_sensor, encode_jpeg, pattern, RandomConfig, Randomiser, PATTERNS};
    let robot = panda();
    let rz = Randomiser::new(RandomConfig::default(), None).unwrap();
    let v = sample_view(&robot, &small_rig(), &mut rand::rngs::StdRng::seed_from_u64(3)).unwrap();
    let draw = |seed: u64| {
        let mut s = Scene::new(v.intrinsics, v.t_cam_base, v.q.clone());
        let sensor = rz.randomise(&mut s, robot.chain.links.len(), &v.points_cam, None, &mut rand::rngs::StdRng::seed_from_u64(seed)).unwrap();
        (s, sensor)
    };
    let (a, sa) = draw(1);
    let (b, sb) = draw(1);
    let (c, _) = draw(2);
    assert!(a == b && sa == sb, "same seed, different scenes");
    assert!(a != c, "different seeds, same scene");
    assert!((1..=4).contains(&a.lights.len()) && a.looks.len() == robot.chain.links.len());
    let Background::Image(bg) = &a.background else { panic!("expected an image background") };
    assert_eq!(bg.dimensions(), (SMALL.width, SMALL.height));
    let noisy = apply_sensor(bg, &sa);
    assert!(noisy == apply_sensor(bg, &sa), "sensor noise is not seeded");
    let jpg = encode_jpeg(&noisy, sa.jpeg_quality).unwrap();
    assert_eq!(image::load_from_memory(&jpg).unwrap().to_rgb8().dimensions(), bg.dimensions());
    let mut rng = rand::rngs::StdRng::seed_from_u64(4);
    for p in PATTERNS {
        let img = pattern(p, 64, 48, &mut rng);
        let mut px: Vec<[u8; 3]> = img.pixels().map(|p| p.0).collect();
        px.sort();
        px.dedup();
        assert!(px.len() >= 2, "{p:?}: a flat image");
    }
    // a folder of images: crops of its pictures, at the image size
    let dir = std::env::temp_dir().join(format!("rk_bg_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    image::RgbImage::from_fn(50, 40, |x, y| image::Rgb([x as u8 * 5, y as u8 * 6, 7])).save(dir.join("a.png")).unwrap();
    let folder = Randomiser::new(RandomConfig { folder_prob: 1.0, ..RandomConfig::default() }, Some(&dir)).unwrap();
    let crop = folder.background(120, 90, &mut rng).unwrap();
    assert_eq!(crop.dimensions(), (120, 90));
    assert!(crop.pixels().all(|p| p.0[2] >= 5 && p.0[2] <= 9), "the crop does not come from the folder's image");
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(Randomiser::new(RandomConfig::default(), Some(std::path::Path::new("/nonexistent/rk"))).is_err());
}

/// The world options (`synth --floor --held-objects --low-res --motion-blur`): off, they
/// draw nothing, so a set renders as it did before them; on, the floor lies under the base,
/// the held object past the last joint and follows it, and the sensor effects change the
/// image without moving it.
#[test]
fn the_world_options_add_a_floor_a_held_object_and_sensor_effects() {
    use robokeygen::render::randomise::{apply_sensor, RandomConfig, Randomiser, Sensor};
    let robot = panda();
    let v = sample_view(&robot, &small_rig(), &mut rand::rngs::StdRng::seed_from_u64(5)).unwrap();
    let joint = *robot.chain.dofs.last().unwrap();
    let flange = v.t_cam_base * robot.chain.fk(&v.q)[robot.chain.joints[joint].child];
    let link = robot.chain.joints[joint].child;
    let at = robokeygen::render::spacer_mount_frame(&robot.chain, link).expect("the Panda's hand is mounted on link 7");
    let dressed_at = |cfg: RandomConfig, flange: DAffine3, mount: DAffine3| {
        let rz = Randomiser::new(cfg, None).unwrap();
        let mut s = Scene::new(v.intrinsics, v.t_cam_base, v.q.clone());
        let fl = robokeygen::render::randomise::Flange { link, pose: flange, mount: Some(mount) };
        let sensor = rz.randomise(&mut s, robot.chain.links.len(), &v.points_cam, Some(fl), &mut rand::rngs::StdRng::seed_from_u64(9)).unwrap();
        (s, sensor)
    };
    let dressed = |cfg: RandomConfig, flange: DAffine3| dressed_at(cfg, flange, flange * at);
    let plain = RandomConfig { props: (0, 0), ..RandomConfig::default() };
    let (before, sensor_before) = dressed(plain.clone(), flange);
    assert!(before.props.is_empty() && sensor_before.low_res == 1.0 && sensor_before.motion_blur.0 == 0.0);
    let world = RandomConfig { floor_prob: 1.0, flange_prob: 1.0, low_res_prob: 1.0, motion_blur_prob: 1.0, ..plain };
    let (a, sensor) = dressed(world.clone(), flange);
    // the same lights, looks and background as without the options: their draws come after
    assert!(a.lights == before.lights && a.looks == before.looks && a.background == before.background);
    assert!(sensor.low_res >= 1.5 && sensor.motion_blur.0 >= 2.0);
    let base_cam = v.t_cam_base.inverse().translation;
    let above = base_cam.z > 0.05;
    let held: Vec<_> = a.props.iter().filter(|p| p.shape != robokeygen::render::PropShape::Box { size: glam::DVec3::new(4.0, 4.0, 0.02) }).collect();
    assert_eq!(a.props.len() - held.len(), above as usize, "one floor slab when the camera is above the base's plane");
    assert!(!held.is_empty());
    for p in &held {
        let d = (p.pose.translation - flange.translation).length();
        assert!(d < 0.45, "a held object {d} m from the last link");
    }
    assert!(a.props.iter().all(|p| !p.in_mask), "nothing in the mask without --mask-held");
    // --mask-held: the same scene, the held object (and only it) drawn into the mask
    let (m, _) = dressed(RandomConfig { held_in_mask: true, ..world.clone() }, flange);
    assert_eq!(m.props.len(), a.props.len());
    for (pm, pa) in m.props.iter().zip(&a.props) {
        let is_held = held.iter().any(|h| h.pose == pa.pose);
        assert_eq!(pm.in_mask, is_held);
        assert_eq!(Prop { in_mask: false, ..*pm }, *pa);
    }
    // --flange-adapters: one more prop, a cylinder on the last link's axis, after every
    // other draw (the scene before it unchanged), in the mask with --mask-held
    let (ad, _) = dressed(RandomConfig { adapter_prob: 1.0, held_in_mask: true, ..world.clone() }, flange);
    assert_eq!(ad.props.len(), a.props.len() + 1);
    assert_eq!(ad.props[..a.props.len()].iter().map(|p| Prop { in_mask: false, ..*p }).collect::<Vec<_>>(), a.props);
    let cyl = ad.props.last().unwrap();
    assert!(matches!(cyl.shape, robokeygen::render::PropShape::Cylinder { .. }) && cyl.in_mask);
    let local = flange.inverse().transform_point3(cyl.pose.translation);
    assert!(local.x.abs() < 1e-9 && local.y.abs() < 1e-9 && (0.09..0.13).contains(&local.z), "adapter centre {local:?} in the last link's frame");
    // --paint: the same scene, the links' looks painted (a colour over half or more)
    let (pa, _) = dressed(RandomConfig { paint_prob: 1.0, ..world.clone() }, flange);
    assert_eq!(pa.props, a.props);
    assert!(pa.looks.iter().all(|l| (0.5..=1.0).contains(&l.paint)) && a.looks.iter().all(|l| l.paint == 0.0));
    assert!(pa.looks.iter().zip(&a.looks).all(|(p, q)| p.specular == q.specular && p.shininess == q.shininess));
    // --spacers: the same scene, then a spacer on the last link; what the hand holds moves
    // out with the hand along the flange's axis by the spacer's length
    let (sp, _) = dressed(RandomConfig { spacer_prob: 1.0, ..world.clone() }, flange);
    let spacer = sp.spacer.expect("a spacer with --spacers 1");
    assert_eq!(spacer.link, robot.chain.joints[joint].child);
    assert!((0.03..=0.10).contains(&spacer.length) && (0.03..=0.045).contains(&spacer.radius), "{spacer:?}");
    assert!(a.spacer.is_none() && sp.lights == a.lights && sp.looks == a.looks && sp.props.len() == a.props.len());
    // --lab-light: the same props and background, then a lab's light: a bright ambient,
    // lights from above the base and a fill from the camera's side, the shell a satin white;
    // a painted arm keeps its paint
    let (ll, _) = dressed(RandomConfig { lab_light_prob: 1.0, ..world.clone() }, flange);
    assert!(ll.props == a.props && ll.background == a.background);
    assert!((0.35..=0.65).contains(&ll.ambient[0]) && a.ambient != ll.ambient, "{:?}", ll.ambient);
    let up = v.t_cam_base.matrix3 * glam::DVec3::Z;
    let (fill, top) = ll.lights.split_last().unwrap();
    assert!((1..=3).contains(&top.len()) && fill.direction.z < 0.0, "{:?}", ll.lights);
    assert!(top.iter().all(|l| l.direction.normalize().dot(up) > 0.84f64.asin().cos() - 1e-9), "{:?} against up {up:?}", top);
    assert!(ll.looks.iter().all(|l| l.tint.iter().all(|t| (t - 1.0).abs() <= 0.03) && (0.05..=0.35).contains(&l.specular)));
    let (pl, _) = dressed(RandomConfig { lab_light_prob: 1.0, paint_prob: 1.0, ..world.clone() }, flange);
    assert!(pl.looks.iter().zip(&pa.looks).all(|(l, p)| l.tint == p.tint && l.paint == p.paint));
    // along the mount's axis, the one the renderer moves the hand along: for a mount turned
    // off the link's z (a rotated flange joint) the held objects follow the mount, not the link
    let tilted = flange * at * DAffine3::from_rotation_x(std::f64::consts::FRAC_PI_2);
    for mount in [flange * at, tilted] {
        let (sp, _) = dressed_at(RandomConfig { spacer_prob: 1.0, ..world.clone() }, flange, mount);
        let spacer = sp.spacer.unwrap();
        let axis = mount.matrix3.z_axis;
        for (ps, pa) in sp.props.iter().zip(&a.props) {
            let d = ps.pose.translation - pa.pose.translation;
            let is_held = held.iter().any(|h| h.pose == pa.pose);
            let want = if is_held { axis * spacer.length } else { glam::DVec3::ZERO };
            assert!((d - want).length() < 1e-9, "held {is_held}: moved {d:?}, expected {want:?}");
        }
    }
    // it follows the link: the same draws with the link moved move the object by as much
    let moved = DAffine3::from_translation(glam::DVec3::new(0.1, 0.0, 0.0)) * flange;
    let (b, _) = dressed(world, moved);
    let shift = b.props.last().unwrap().pose.translation - a.props.last().unwrap().pose.translation;
    assert!((shift - glam::DVec3::new(0.1, 0.0, 0.0)).length() < 1e-9, "{shift:?}");
    // the sensor effects: an edge is softened, a flat image stays flat, sizes are kept
    let img = image::RgbImage::from_fn(64, 48, |x, _| image::Rgb(if x < 32 { [0; 3] } else { [200; 3] }));
    for s in [Sensor { low_res: 3.0, ..Sensor::clean(90) }, Sensor { motion_blur: (6.0, 0.0), ..Sensor::clean(90) }] {
        let out = apply_sensor(&img, &s);
        assert_eq!(out.dimensions(), img.dimensions());
        assert!(out.get_pixel(31, 10).0[0] > 0 || out.get_pixel(32, 10).0[0] < 200, "{s:?}: the edge is as sharp as before");
        let flat = image::RgbImage::from_pixel(64, 48, image::Rgb([90, 90, 90]));
        assert_eq!(apply_sensor(&flat, &s), flat, "{s:?}");
    }
}

/// A spacer moves the links below the flange out along its axis and fills the gap with a
/// cylinder drawn as the last link; the keypoints' places and labels stay the URDF's.
#[test]
fn a_spacer_moves_the_hand_out_and_keeps_the_labels() {
    let Some(r) = renderer() else { return };
    let robot = panda();
    let v = sample_view(&robot, &small_rig(), &mut rand::rngs::StdRng::seed_from_u64(11)).unwrap();
    let scene = Scene::new(v.intrinsics, v.t_cam_base, v.q.clone());
    let link7 = robot.chain.link_index("panda_link7").unwrap();
    let hand = robot.chain.link_index("panda_hand").unwrap();
    let spacer = robokeygen::render::Spacer { link: link7, length: 0.08, radius: 0.04, color: [0.7; 3], look: Look::default() };
    let plain = r.render(&scene).unwrap();
    let moved = r.render(&Scene { spacer: Some(spacer), ..scene.clone() }).unwrap();
    assert_eq!(moved.keypoints.iter().map(|k| k.uv).collect::<Vec<_>>(), plain.keypoints.iter().map(|k| k.uv).collect::<Vec<_>>());
    // the hand's mask centroid moves by about the spacer's length, projected
    let centroid = |f: &Frame, l: usize| {
        let px: Vec<(f64, f64)> = (0..f.height).flat_map(|y| (0..f.width).map(move |x| (x, y))).filter(|&(x, y)| f.link_at(x, y) == Some(l)).map(|(x, y)| (x as f64, y as f64)).collect();
        assert!(px.len() > 20, "link {l}: {} pixels", px.len());
        let n = px.len() as f64;
        glam::DVec2::new(px.iter().map(|p| p.0).sum::<f64>() / n, px.iter().map(|p| p.1).sum::<f64>() / n)
    };
    let fk = robot.chain.fk(&v.q);
    let flange = v.t_cam_base * fk[link7];
    let a = v.t_cam_base.transform_point3(fk[hand].translation);
    let b = a + flange.matrix3.z_axis * 0.08;
    let want = v.intrinsics.project(b) - v.intrinsics.project(a);
    let got = centroid(&moved, hand) - centroid(&plain, hand);
    assert!((got - want).length() < 0.35 * want.length() + 1.5, "hand moved {got:?}, expected about {want:?}");
    // the cylinder is drawn as the last link: more of its pixels, none as a prop
    let count = |f: &Frame, l: usize| f.mask.iter().filter(|&&m| m as usize == l + 1).count();
    assert!(count(&moved, link7) > count(&plain, link7), "{} -> {} last-link pixels", count(&plain, link7), count(&moved, link7));
    // a spacer on a link with nothing mounted on it is refused
    let tip = robot.chain.link_index("panda_leftfinger").unwrap();
    let err = r.render(&Scene { spacer: Some(robokeygen::render::Spacer { link: tip, ..spacer }), ..scene }).unwrap_err().to_string();
    assert!(err.contains("nothing is mounted"), "{err}");
}

#[test]
fn a_prop_in_front_of_a_keypoint_occludes_it() {
    let Some(r) = renderer() else { return };
    let robot = panda();
    let v = sample_view(&robot, &small_rig(), &mut rand::rngs::StdRng::seed_from_u64(11)).unwrap();
    let mut scene = Scene::new(v.intrinsics, v.t_cam_base, v.q.clone());
    let i = 12;
    let free = r.render(&scene).unwrap();
    scene.props.push(Prop { shape: PropShape::Sphere { radius: 0.03 }, pose: DAffine3::from_translation(v.points_cam[i] * 0.7), color: [1.0, 1.0, 0.0], look: Look::default(), in_mask: false });
    let f = r.render(&scene).unwrap();
    let kp = &f.keypoints[i];
    assert!(kp.in_image && kp.occluded && kp.surface_link.is_none(), "{kp:?} (without the sphere: {:?})", free.keypoints[i]);
    let (x, y) = pixel_of(kp.uv, f.width, f.height).unwrap();
    assert_eq!(f.link_at(x, y), None, "props are not in the mask");
    assert_eq!(f.mask[(y * f.width + x) as usize], 0);
    // a held prop (`synth --mask-held`) is in the mask as HELD_MASK_ID, and occludes as before
    scene.props.last_mut().unwrap().in_mask = true;
    let held = r.render(&scene).unwrap();
    assert_eq!(held.mask[(y * f.width + x) as usize], robokeygen::render::HELD_MASK_ID);
    assert_eq!(held.link_at(x, y), None, "a held prop is no link");
    assert_eq!(held.keypoints, f.keypoints, "the labels do not depend on whether a prop is in the mask");
    assert_eq!(held.rgb, f.rgb);
    let n_held = held.mask.iter().filter(|&&m| m == robokeygen::render::HELD_MASK_ID).count();
    assert!(n_held > 20 && held.mask.iter().zip(&f.mask).all(|(&a, &b)| a == b || a == robokeygen::render::HELD_MASK_ID), "{n_held} held pixels");
    let d = f.depth_at(x, y).unwrap() as f64;
    assert!((d - (v.points_cam[i].z * 0.7 - 0.03)).abs() < 0.01, "sphere front at {d}");
}

fn tmp_dir(tag: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("rk_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// DREAM output: labels agree with FK and the intrinsics to 1e-6, the mask file is the
/// rendered mask, runs resume, and a re-rendered frame has the same bytes.
#[test]
fn rgb_dataset_labels_agree_with_fk_and_runs_resume() {
    use robokeygen::data::dream::{read_camera_settings, read_frame, scan_dataset, LengthUnit};
    use robokeygen::data::synth::Motion;
    use robokeygen::render::dataset::{frame_files, sequence_dir, sequence_views, write_rgb_dataset, RgbSetSpec};
    use robokeygen::render::randomise::{RandomConfig, Randomiser, SceneMode};
    let Some(r) = renderer() else { return };
    let robot = panda();
    let rig = small_rig();
    let rz = Randomiser::new(RandomConfig::default(), None).unwrap();
    let spec = RgbSetSpec { rig: &rig, motion: Motion::default(), camera_name: "small", frames: 5, seq_len: 2, seed: 7, randomiser: Some(&rz), scene: SceneMode::Frame, crop: None };
    let out = tmp_dir("rgbset");
    let rep = write_rgb_dataset(std::slice::from_ref(r), &robot, &spec, &out, || {}).unwrap();
    assert_eq!((rep.sequences, rep.rendered, rep.skipped), (3, 5, 0));
    let ds = scan_dataset(&out).unwrap();
    assert_eq!(ds.len(), 5);
    for s in 0..3 {
        let dir = sequence_dir(&out, s);
        assert_eq!(read_camera_settings(&dir.join("_camera_settings.json")).unwrap(), SMALL);
        let len = if s < 2 { 2 } else { 1 };
        let views = sequence_views(&robot, &spec, s, len).unwrap();
        for (f, v) in views.iter().enumerate() {
            let [jpg, mask, json] = frame_files(&dir, f);
            let fr = read_frame(&json, LengthUnit::M).unwrap();
            let pose = fr.pose().unwrap();
            assert!((pose.translation - v.t_cam_base.translation).length() < 1e-9);
            assert!((pose.matrix3 - v.t_cam_base.matrix3).to_cols_array().iter().all(|x| x.abs() < 1e-9));
            let pts = robot.model_points_cam(&pose, &fr.joints.iter().map(|j| j.1).collect::<Vec<_>>());
            for (i, p) in robot.keypoints.points.iter().enumerate() {
                for name in &p.names {
                    let k = fr.keypoint(name).unwrap_or_else(|| panic!("{name} missing"));
                    let loc = k.location.unwrap();
                    assert!((loc - pts[i]).length() < 1e-6, "{name}: location {loc:?} vs FK {:?}", pts[i]);
                    assert!((k.projected_location.unwrap() - SMALL.project(loc)).length() < 1e-6, "{name}: projected_location");
                    assert!(k.visible.is_some());
                }
            }
            let m = image::open(&mask).unwrap().to_luma8();
            assert_eq!(m.dimensions(), (SMALL.width, SMALL.height));
            let rendered = r.render(&robokeygen::render::dataset::frame_scene(&robot, &spec, &views, s, f).unwrap().0).unwrap();
            assert!(m.as_raw().iter().zip(&rendered.mask).all(|(a, b)| *a as u16 == *b), "mask file differs from the render");
            for (k, name) in rendered.keypoints.iter().zip(robot.keypoints.points.iter().map(|p| &p.names[0])) {
                assert_eq!(fr.keypoint(name).unwrap().visible, Some(k.visible()));
            }
            assert_eq!(image::open(&jpg).unwrap().to_rgb8().dimensions(), (SMALL.width, SMALL.height));
        }
    }
    // resume: nothing rendered again; a removed frame comes back byte for byte
    let [jpg, _, json] = frame_files(&sequence_dir(&out, 1), 1);
    let before = (std::fs::read(&jpg).unwrap(), std::fs::read(&json).unwrap());
    let rep = write_rgb_dataset(std::slice::from_ref(r), &robot, &spec, &out, || {}).unwrap();
    assert_eq!((rep.rendered, rep.skipped), (0, 5));
    std::fs::remove_file(&json).unwrap();
    std::fs::remove_file(&jpg).unwrap();
    let rep = write_rgb_dataset(std::slice::from_ref(r), &robot, &spec, &out, || {}).unwrap();
    assert_eq!((rep.rendered, rep.skipped), (1, 4));
    assert!(before == (std::fs::read(&jpg).unwrap(), std::fs::read(&json).unwrap()), "the re-rendered frame differs");
    // two renderers on two devices share the sequences out and write the same bytes
    let ctx2 = robokeygen::gpu::context_or_skip("render").unwrap().unwrap();
    let r2 = Renderer::with_geometry(Arc::new(ctx2), &robot, r.geometry().clone()).unwrap();
    let out2 = tmp_dir("rgbset-two");
    let rep = write_rgb_dataset(&[Renderer::with_geometry(r.context().clone(), &robot, r.geometry().clone()).unwrap(), r2], &robot, &spec, &out2, || {}).unwrap();
    assert_eq!((rep.sequences, rep.rendered, rep.skipped), (3, 5, 0));
    for s in 0..3 {
        for f in 0..if s < 2 { 2 } else { 1 } {
            for (a, b) in frame_files(&sequence_dir(&out, s), f).iter().zip(frame_files(&sequence_dir(&out2, s), f)) {
                assert!(std::fs::read(a).unwrap() == std::fs::read(&b).unwrap(), "{} differs with two renderers", b.display());
            }
        }
    }
    std::fs::remove_dir_all(&out).unwrap();
    std::fs::remove_dir_all(&out2).unwrap();
}

/// The command line: a FILE.json camera, then a contact sheet of the result.
#[test]
fn synth_and_contact_sheet_commands_run() {
    if renderer().is_none() {
        return;
    }
    let out = tmp_dir("cli");
    std::fs::create_dir_all(&out).unwrap();
    let cam = out.join("cam.json");
    std::fs::write(&cam, r#"{"fx": 131.25, "fy": 131.25, "cx": 80, "cy": 60, "width": 160, "height": 120}"#).unwrap();
    let bin = env!("CARGO_BIN_EXE_robokeygen");
    let data = out.join("data");
    let st = std::process::Command::new(bin).args(["synth", "--camera", cam.to_str().unwrap(), "--frames", "2", "--seq-len", "2", "--seed", "3", "--out", data.to_str().unwrap()]).status().unwrap();
    assert!(st.success());
    assert!(data.join("seq0000/000001.rgb.jpg").is_file() && data.join("seq0000/000001.mask.png").is_file());
    let sheet = out.join("sheet.png");
    let st = std::process::Command::new(bin).args(["synth", "contact-sheet", data.to_str().unwrap(), "--out", sheet.to_str().unwrap(), "--n", "2", "--cols", "2", "--tile-width", "80"]).status().unwrap();
    assert!(st.success());
    let img = image::open(&sheet).unwrap();
    assert_eq!((img.width(), img.height()), (2 * 82 + 2, 60 + 4));
    std::fs::write(&cam, r#"{"fx": -1, "fy": 131.25, "cx": 80, "cy": 60, "width": 160, "height": 120}"#).unwrap();
    let o = std::process::Command::new(bin).args(["synth", "--camera", cam.to_str().unwrap(), "--frames", "1", "--out", data.to_str().unwrap()]).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("fx"), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::remove_dir_all(&out).unwrap();
}

/// Images per second at 640x480 with the full Panda, render + read-back + labels (no
/// files): robokeygen::render::bench, which `robokeygen bench render` prints too. Run: cargo
/// test --release --test render throughput -- --ignored --nocapture
#[test]
#[ignore]
fn throughput_640x480() {
    let Some(ctx) = robokeygen::gpu::context_or_skip("render").unwrap() else { return };
    let mut r = Renderer::with_context(Arc::new(ctx), &panda()).unwrap();
    let rows = robokeygen::render::bench::bench_render(&mut r, &panda(), 40).unwrap();
    eprintln!("render on {}, {} triangles:\n{}", r.context().describe(), r.triangles(), robokeygen::render::bench::bench_table(&rows));
    assert_eq!(rows.len(), 4);
}

/// `robokeygen bench render` (the device check's renderer figure) runs and prints its table.
#[test]
fn bench_render_command_prints_its_rows() {
    if renderer().is_none() {
        return;
    }
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen")).args(["bench", "render", "--frames", "1"]).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    for setting in ["| MSAA |", "| one pass |", "| one pass, culled |", "| robot 16x smaller, one pass, culled |"] {
        assert!(text.contains(setting), "no row {setting:?} in:\n{text}");
    }
}

/// The Panda at a 20,000-triangle budget (`synth --triangles 20000`): the whole budget is
/// used, every link keeps triangles, and on sampled views the mask differs from the full
/// meshes' on under 1 % of the robot's pixels (experiments render measures it at 640 x 480).
#[test]
fn simplified_panda_keeps_its_masks() {
    let Some(full) = renderer() else { return };
    let geometry = full.geometry().simplified(20_000);
    let tris = geometry.mesh.triangles();
    assert!((18_000..=20_000).contains(&tris), "{tris} triangles");
    let links = |g: &RobotGeometry| {
        let mut s: Vec<u32> = g.mesh.vertices.iter().map(|v| v.slot).collect();
        s.sort();
        s.dedup();
        s
    };
    assert_eq!(links(&geometry), links(full.geometry()));
    let simple = Renderer::with_geometry(full.context().clone(), &panda(), geometry).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let rig = small_rig();
    let scenes: Vec<Scene> = (0..4).map(|_| sample_view(&panda(), &rig, &mut rng).map(|v| Scene::new(v.intrinsics, v.t_cam_base, v.q)).unwrap()).collect();
    let f = robokeygen::render::bench::fidelity(full, &simple, &scenes).unwrap();
    assert!(f.mask_changed < 0.01, "{:.3} % of mask pixels changed", 100.0 * f.mask_changed);
    assert!(f.mask_changed > 0.0, "nothing changed: was the mesh simplified at all?");
}

/// `--scene sequence` (the default): the frames of a sequence share background, props and
/// materials, their lights drift by at most `DRIFT`, and each frame has its own sensor
/// noise; `--scene frame` draws a new background per frame. No GPU needed.
#[test]
fn a_sequence_keeps_its_scene() {
    use robokeygen::data::synth::Motion;
    use robokeygen::render::dataset::{frame_scene, sequence_views, RgbSetSpec};
    use robokeygen::render::randomise::{RandomConfig, Randomiser, SceneMode, DRIFT};
    let robot = panda();
    let rig = small_rig();
    let rz = Randomiser::new(RandomConfig { props: (2, 3), ..RandomConfig::default() }, None).unwrap();
    let mut spec = RgbSetSpec { rig: &rig, motion: Motion::default(), camera_name: "small", frames: 6, seq_len: 3, seed: 9, randomiser: Some(&rz), scene: SceneMode::Sequence, crop: None };
    let views = sequence_views(&robot, &spec, 1, 3).unwrap();
    let scenes: Vec<_> = (0..3).map(|f| frame_scene(&robot, &spec, &views, 1, f).unwrap()).collect();
    let (first, s0) = &scenes[0];
    for (scene, sensor) in &scenes[1..] {
        assert_eq!(scene.background, first.background);
        assert_eq!(scene.props, first.props);
        assert_eq!(scene.looks, first.looks);
        assert_eq!(scene.lights.len(), first.lights.len());
        for (l, m) in scene.lights.iter().zip(&first.lights) {
            assert!(l.direction.angle_between(m.direction) <= 2.0 * DRIFT + 1e-9);
            for c in 0..3 {
                assert!((l.color[c] / m.color[c] - 1.0).abs() <= 2.1 * DRIFT && l.color[c] != m.color[c]);
            }
        }
        assert_ne!(sensor.noise_seed, s0.noise_seed);
    }
    // another sequence, another scene
    let other = frame_scene(&robot, &spec, &sequence_views(&robot, &spec, 0, 3).unwrap(), 0, 0).unwrap().0;
    assert_ne!(other.background, first.background);
    spec.scene = SceneMode::Frame;
    let (a, b) = (frame_scene(&robot, &spec, &views, 1, 0).unwrap().0, frame_scene(&robot, &spec, &views, 1, 1).unwrap().0);
    assert_ne!(a.background, b.background);
}

/// `synth --clutter`: a lab-like background of the image's size, the same for the same
/// seed, its objects textured from the folder's photographs; off, no draw at all.
#[test]
fn clutter_backgrounds_are_seeded_and_textured_from_the_folder() {
    use robokeygen::render::randomise::{RandomConfig, Randomiser};
    let dir = std::env::temp_dir().join(format!("rk-clutter-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // a colour no grey of the clutter and no procedural pattern is likely to hit exactly
    image::RgbImage::from_pixel(64, 48, image::Rgb([13, 200, 77])).save(dir.join("a.png")).unwrap();
    let cfg = RandomConfig { clutter_prob: 1.0, ..RandomConfig::default() };
    let with_folder = Randomiser::new(cfg.clone(), Some(&dir)).unwrap();
    let draw = |rz: &Randomiser, seed: u64| rz.background(160, 120, &mut rand::rngs::StdRng::seed_from_u64(seed)).unwrap();
    let a = draw(&with_folder, 3);
    assert_eq!(a.dimensions(), (160, 120));
    assert_eq!(a, draw(&with_folder, 3), "same seed, same clutter");
    assert_ne!(a, draw(&with_folder, 4));
    let textured = (0..4).map(|s| draw(&with_folder, s)).filter(|img| img.pixels().any(|p| p.0 == [13, 200, 77])).count();
    assert!(textured >= 3, "only {textured} of 4 clutters hold the folder's photograph");
    let bare = Randomiser::new(cfg, None).unwrap();
    assert!(!draw(&bare, 3).pixels().any(|p| p.0 == [13, 200, 77]));
    // many hard edges, as shelves of objects have: a busy image, not a flat wall
    let edges = (1..160).flat_map(|x| (0..120).map(move |y| (x, y))).filter(|&(x, y)| a.get_pixel(x, y).0.iter().zip(a.get_pixel(x - 1, y).0).any(|(p, q)| p.abs_diff(q) > 30)).count();
    assert!(edges > 200, "{edges} strong horizontal steps in a clutter");
    // off: the draw sequence is the one of a randomiser without the option
    let off = Randomiser::new(RandomConfig::default(), Some(&dir)).unwrap();
    let (mut r1, mut r2) = (rand::rngs::StdRng::seed_from_u64(8), rand::rngs::StdRng::seed_from_u64(8));
    let zero = Randomiser::new(RandomConfig { clutter_prob: 0.0, ..RandomConfig::default() }, Some(&dir)).unwrap();
    assert_eq!(off.background(80, 60, &mut r1).unwrap(), zero.background(80, 60, &mut r2).unwrap());
    assert_eq!(rand::Rng::random::<u64>(&mut r1), rand::Rng::random::<u64>(&mut r2));
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(Randomiser::new(RandomConfig { clutter_prob: 1.5, ..RandomConfig::default() }, None).is_err());
}

/// `synth --cut`: a cut clip keeps at least half of the keypoints in the image and puts
/// some outside in a share of clips; off, every keypoint stays inside, as before.
#[test]
fn cut_clips_leave_part_of_the_arm_outside_the_image() {
    use robokeygen::data::synth::{sample_sequence, Motion};
    let robot = panda();
    let k = SMALL;
    let outside = |rig: &CameraRig, seed: u64| -> (usize, usize) {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let views = sample_sequence(&robot, rig, &Motion::default(), 3, &mut rng).unwrap();
        let n = views[0].uv.len();
        let most_out = views.iter().map(|v| v.uv.iter().filter(|p| !k.in_image(**p)).count()).max().unwrap();
        (most_out, n)
    };
    let whole = small_rig();
    for seed in 0..8 {
        assert_eq!(outside(&whole, seed).0, 0, "seed {seed}: a keypoint outside without --cut");
    }
    let cut = CameraRig { cut_prob: 1.0, ..small_rig() };
    let results: Vec<(usize, usize)> = (0..8).map(|s| outside(&cut, s)).collect();
    assert!(results.iter().all(|&(out, n)| out * 2 <= n), "{results:?}: more than half of the keypoints outside");
    assert!(results.iter().all(|r| r.0 > 0), "{results:?}: a cut clip that the border does not cut");
}

/// `synth --hand-side`: a hand-side clip's camera sees the hand nearer than the base (the
/// real lab video's base is 1.4-5 times as far as the hand) clearly more than cameras from
/// uniform directions at the same distances do.
#[test]
fn hand_side_cameras_see_the_hand_nearer_than_the_base() {
    use robokeygen::data::synth::{sample_sequence, Motion};
    let robot = panda();
    let hand = robot.keypoints.points.iter().position(|p| p.names.iter().any(|n| n == "panda_hand")).unwrap();
    let base = robot.keypoints.points.iter().position(|p| p.names.iter().any(|n| n == "panda_link0")).unwrap();
    let median_ratio = |rig: &CameraRig| {
        let mut r: Vec<f64> = (0..40)
            .map(|s| {
                let v = &sample_sequence(&robot, rig, &Motion::default(), 2, &mut rand::rngs::StdRng::seed_from_u64(s)).unwrap()[0];
                v.points_cam[base].length() / v.points_cam[hand].length()
            })
            .collect();
        r.sort_by(f64::total_cmp);
        r[r.len() / 2]
    };
    let near = CameraRig { distance: (0.4, 1.0), ..CameraRig::default() };
    let (uniform, hand_side) = (median_ratio(&near), median_ratio(&CameraRig { hand_side_prob: 1.0, ..near.clone() }));
    assert!(hand_side > 1.6 && hand_side > uniform + 0.3, "base / hand distance, median: uniform {uniform:.2}, hand side {hand_side:.2}");
}

/// A painted link (`Look::paint` 1) shows its tint everywhere, the black caps too; paint 0
/// renders as before.
#[test]
fn a_painted_arm_takes_its_tint_over_its_own_colours() {
    let Some(r) = renderer() else { return };
    let robot = panda();
    let v = sample_view(&robot, &small_rig(), &mut rand::rngs::StdRng::seed_from_u64(21)).unwrap();
    let mut scene = Scene::new(v.intrinsics, v.t_cam_base, v.q.clone());
    scene.background = Background::Solid([0, 0, 0]);
    let n = robot.chain.links.len();
    scene.looks = vec![Look { paint: 0.0, ..Look::default() }; n];
    let plain = r.render(&scene).unwrap();
    assert_eq!(plain, r.render(&Scene { looks: Vec::new(), ..scene.clone() }).unwrap(), "paint 0 is the default look");
    scene.looks = vec![Look { tint: [1.0, 0.0, 0.0], paint: 1.0, ..Look::default() }; n];
    let red = r.render(&scene).unwrap();
    let arm: Vec<usize> = (0..red.mask.len()).filter(|&i| red.mask[i] > 0).collect();
    assert!(arm.len() > 500);
    let reddish = arm.iter().filter(|&&i| { let p = red.rgb.as_raw(); p[i * 3] as u32 > 20 + p[i * 3 + 1] as u32 + p[i * 3 + 2] as u32 }).count();
    let before = arm.iter().filter(|&&i| { let p = plain.rgb.as_raw(); p[i * 3] as u32 > 20 + p[i * 3 + 1] as u32 + p[i * 3 + 2] as u32 }).count();
    assert!(reddish * 10 > arm.len() * 9 && before * 10 < arm.len(), "red pixels: {reddish} of {} painted, {before} before", arm.len());
    assert_eq!(red.mask, plain.mask);
}
