//! `plot-curve`: validation logs to a PNG, and with --summary a table whose last column
//! compares the runs at the shortest run's end (linear interpolation between points).

mod common;

#[test]
fn plot_curve_draws_and_summarises_at_equal_cpu_time() {
    let dir = common::scratch("plot_curve", "summary");
    let (a, b) = (dir.join("a/detector.val.jsonl"), dir.join("b/detector.val.jsonl"));
    for p in [&a, &b] {
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    }
    // a: 0 h -> 10 px, 1 h -> 6 px; b: 0 h -> 12 px, 0.5 h -> 9 px (the shorter run)
    std::fs::write(&a, "{\"cpu_s\": 0, \"median_px\": 10.0}\n{\"cpu_s\": 3600, \"median_px\": 6.0}\n").unwrap();
    std::fs::write(&b, "{\"cpu_s\": 0, \"median_px\": 12.0}\n{\"cpu_s\": 1800, \"median_px\": 9.0}\n").unwrap();
    let (png, md) = (dir.join("c.png"), dir.join("c.md"));
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen")).arg("plot-curve").args([&a, &b]).arg("--out").arg(&png).arg("--summary").arg(&md).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
    let text = std::fs::read_to_string(&md).unwrap();
    let row = |name: &str| text.lines().find(|l| l.starts_with(&format!("| {name} |"))).unwrap_or_else(|| panic!("no row {name} in\n{text}")).to_string();
    assert!(row("a").ends_with("| 8.00 |"), "{text}");
    assert!(row("b").ends_with("| 9.00 |") && row("b").contains("| 0.500, 9.00 |"), "{text}");
    // a,b: b continues a, its x counted on from a's last point (1 h): 1.5 h -> 9 px
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen")).arg("plot-curve").arg(format!("{},{}", a.display(), b.display())).arg("--label").arg("ab").arg("--out").arg(&png).arg("--summary").arg(&md).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&md).unwrap();
    let row = text.lines().find(|l| l.starts_with("| ab |")).unwrap_or_else(|| panic!("{text}"));
    assert!(row.contains("| 4 |") && row.contains("| 1.500, 9.00 |"), "{text}");
    // a bad line names the file and line
    std::fs::write(&b, "{\"cpu_s\": 0}\n").unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_robokeygen")).arg("plot-curve").arg(&b).arg("--out").arg(&png).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("line 1") && err.contains("median_px"), "{err}");
}

/// The summary's best point is the highest for scores, the lowest for errors, whatever set
/// prefix the field carries (`panda_1_unique.mean_iou`).
#[test]
fn plot_curve_best_is_the_highest_score() {
    let dir = common::scratch("plot_curve", "best");
    let a = dir.join("s/segmenter.val.jsonl");
    std::fs::create_dir_all(a.parent().unwrap()).unwrap();
    std::fs::write(&a, "{\"cpu_s\": 0, \"real.mean_iou\": 0.1, \"real.median_px\": 30.0}\n{\"cpu_s\": 1800, \"real.mean_iou\": 0.6, \"real.median_px\": 9.0}\n{\"cpu_s\": 3600, \"real.mean_iou\": 0.4, \"real.median_px\": 12.0}\n").unwrap();
    for (y, best) in [("real.mean_iou", "| 0.500, 0.60 |"), ("real.median_px", "| 0.500, 9.00 |")] {
        let (png, md) = (dir.join("c.png"), dir.join("c.md"));
        common::run_bin(&["plot-curve", a.to_str().unwrap(), "--y", y, "--out", png.to_str().unwrap(), "--summary", md.to_str().unwrap()]);
        let text = std::fs::read_to_string(&md).unwrap();
        assert!(text.contains(best), "{y}: {text}");
    }
}
