//! PNG line charts: size, drawn content, series colours, input errors.

use robokeygen::plot::{line_chart_png, series_colour, Chart, Series, HEIGHT, WIDTH};
use std::path::PathBuf;

/// A fresh folder under the system temp dir for this test.
fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("robokeygen-plot-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn two_series() -> Vec<Series> {
    let ks = [1.0, 3.0, 10.0, 30.0, 100.0];
    vec![
        Series { name: "ours".into(), points: ks.iter().map(|&k: &f64| (k, 0.5 + 0.1 * k.log10())).collect() },
        Series { name: "baseline".into(), points: ks.iter().map(|&k: &f64| (k, 0.4 + 0.05 * k.log10())).collect() },
    ]
}

const AUC_CHART: Chart<'static> = Chart {
    title: "AUC vs K",
    x_label: "K (candidates)",
    y_label: "AUC",
    x_log: true,
    y_range: Some((0.0, 1.0)),
};

/// Number of pixels exactly equal to `c`.
fn count_colour(img: &image::RgbImage, c: [u8; 3]) -> usize {
    img.pixels().filter(|p| p.0 == c).count()
}

fn draw_and_read(name: &str, chart: &Chart, series: &[Series]) -> image::RgbImage {
    let dir = temp_dir(name);
    let path = dir.join("chart.png");
    line_chart_png(&path, chart, series).unwrap();
    let img = image::open(&path).unwrap().to_rgb8();
    // For looking at the charts by eye: PLOT_TEST_OUT=/some/dir keeps a copy of each.
    if let Some(out) = std::env::var_os("PLOT_TEST_OUT") {
        std::fs::copy(&path, PathBuf::from(out).join(format!("{name}.png"))).unwrap();
    }
    // Atomic write leaves no temp file behind.
    let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, vec![std::ffi::OsString::from("chart.png")]);
    let _ = std::fs::remove_dir_all(&dir);
    img
}

#[test]
fn log_x_chart_has_size_and_series_colours() {
    let img = draw_and_read("log", &AUC_CHART, &two_series());
    assert_eq!((img.width(), img.height()), (WIDTH, HEIGHT));
    assert_eq!((WIDTH, HEIGHT), (900, 560));
    let first = img.get_pixel(0, 0).0;
    assert!(img.pixels().any(|p| p.0 != first), "image is a single colour");
    // Lines + markers + legend sample: well over a few hundred pixels per series.
    for i in 0..2 {
        let n = count_colour(&img, series_colour(i));
        assert!(n > 300, "series {i} colour {:?} on only {n} pixels", series_colour(i));
    }
    // A colour no series uses is absent, so the counts above are not background noise.
    assert_eq!(count_colour(&img, series_colour(2)), 0);
}

#[test]
fn text_is_rendered_without_system_fonts() {
    // Same chart with and without a title: the title's glyphs must change dark pixels in the
    // top band (bundled font drawn), where there is nothing but background otherwise.
    let dark_in_top = |img: &image::RgbImage| {
        (0..30).flat_map(|y| (0..WIDTH).map(move |x| (x, y)))
            .filter(|&(x, y)| img.get_pixel(x, y).0.iter().all(|&v| v < 128)).count()
    };
    let titled = draw_and_read("titled", &AUC_CHART, &two_series());
    let untitled = draw_and_read("untitled", &Chart { title: "", ..AUC_CHART }, &two_series());
    assert!(dark_in_top(&titled) > 50, "title text not drawn: {} dark pixels", dark_in_top(&titled));
    assert_eq!(dark_in_top(&untitled), 0);
}

#[test]
fn linear_add_curve_with_many_points() {
    // ADD cumulative curve: fraction of frames with ADD <= t for t in 0..0.1 m (101 points, no markers).
    let ts: Vec<f64> = (0..=100).map(|i| i as f64 * 0.001).collect();
    let curve = |scale: f64| ts.iter().map(|&t| (t, 1.0 - (-t / scale).exp())).collect::<Vec<_>>();
    let series = vec![
        Series { name: "diffusion".into(), points: curve(0.02) },
        Series { name: "regression".into(), points: curve(0.04) },
        Series { name: "ik only".into(), points: curve(0.06) },
    ];
    let chart = Chart { title: "ADD", x_label: "threshold (m)", y_label: "fraction", x_log: false, y_range: None };
    let img = draw_and_read("add", &chart, &series);
    assert_eq!((img.width(), img.height()), (WIDTH, HEIGHT));
    for i in 0..3 {
        assert!(count_colour(&img, series_colour(i)) > 300, "series {i} not drawn");
    }
}

#[test]
fn empty_series_list_is_an_error_naming_the_path() {
    let path = temp_dir("empty").join("empty.png");
    let err = format!("{}", line_chart_png(&path, &AUC_CHART, &[]).unwrap_err());
    assert!(err.contains("empty.png") && err.contains("series list is empty"), "{err}");
    assert!(!path.exists());
    let no_points = [Series { name: "hollow".into(), points: vec![] }];
    let err = format!("{}", line_chart_png(&path, &AUC_CHART, &no_points).unwrap_err());
    assert!(err.contains("'hollow' has no points"), "{err}");
}

#[test]
fn bad_points_and_ranges_are_errors() {
    let path = temp_dir("nan").join("nan.png");
    let mut s = two_series();
    s[1].points[2].1 = f64::NAN;
    let err = format!("{}", line_chart_png(&path, &AUC_CHART, &s).unwrap_err());
    assert!(err.contains("nan.png") && err.contains("'baseline' point 2") && err.contains("finite"), "{err}");

    let mut s = two_series();
    s[0].points[0].0 = 0.0;
    let err = format!("{}", line_chart_png(&path, &AUC_CHART, &s).unwrap_err());
    assert!(err.contains("log x axis needs x > 0"), "{err}");

    let flipped = Chart { y_range: Some((1.0, 0.0)), ..AUC_CHART };
    let err = format!("{}", line_chart_png(&path, &flipped, &two_series()).unwrap_err());
    assert!(err.contains("y_range"), "{err}");
    assert!(!path.exists());
}

#[test]
fn single_point_series_is_drawn() {
    let s = [Series { name: "one".into(), points: vec![(10.0, 0.7)] }];
    let img = draw_and_read("single", &Chart { y_range: None, ..AUC_CHART }, &s);
    assert!(count_colour(&img, series_colour(0)) > 20);
}
