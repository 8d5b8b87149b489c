//! Concentric-neutral (CNData) and tape-shield (TSData) cable impedances against
//! OpenDSS's cable constants (`data/cables/cables.dss`; `data/cables/make_reference.py`
//! made `opendss_cables.csv` with DSS C-API 0.14.5 through dss-python 0.15.7): IEEE 13's
//! CN cable (whose published LineCode.mtx606 it also reproduces), CN cables with a bare
//! neutral by geometry and by spacing (`cncables=` with `wires=`), a tape-shielded cable
//! with a separate neutral, under the Deri and Carson earth models.

use plant::network::Line;
use std::collections::HashMap;
use std::path::Path;

fn data(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/cables")
        .join(name)
}

/// (r ohm/km, x ohm/km, c nF/km) of a line's entry (i, j).
fn entry(l: &Line, i: usize, j: usize) -> [f64; 3] {
    [
        l.r_ohm_per_m.get(i, j) * 1e3,
        l.x_ohm_per_m.get(i, j) * 1e3,
        l.c_f_per_m.get(i, j) * 1e12,
    ]
}

/// Bounds: the reference prints 10 significant figures (5e-10 relative); both sides
/// evaluate the same closed forms in double precision. Measured: 2.3e-10 of each
/// matrix's largest entry. Bound 2e-9 relative (a unit slip or a wrong distance moves
/// entries by percents).
#[test]
fn cable_impedances_match_opendss() {
    let script = plant::dss::read_file(&data("cables.dss")).unwrap();
    let lines: HashMap<&str, &Line> = script
        .network
        .lines
        .iter()
        .map(|l| (l.name.as_str(), l))
        .collect();
    let text = std::fs::read_to_string(data("opendss_cables.csv")).unwrap();
    let mut want: HashMap<String, Vec<(usize, usize, [f64; 3])>> = HashMap::new();
    for row in text.lines().skip(1) {
        let f: Vec<&str> = row.split(',').collect();
        let v = |k: usize| f[k].parse::<f64>().unwrap();
        want.entry(f[0].to_string()).or_default().push((
            f[1].parse::<usize>().unwrap() - 1,
            f[2].parse::<usize>().unwrap() - 1,
            [v(3), v(4), v(5)],
        ));
    }
    assert_eq!(want.len(), 6);
    let mut worst = 0.0f64;
    for (name, entries) in &want {
        let l = lines[name.as_str()];
        for q in 0..3 {
            let scale = entries.iter().map(|e| e.2[q].abs()).fold(0.0f64, f64::max);
            for &(i, j, w) in entries {
                let got = entry(l, i, j)[q];
                let rel = (got - w[q]).abs() / scale;
                assert!(
                    rel < 2e-9,
                    "{name} ({i},{j}) quantity {q}: gfems {got}, OpenDSS {}",
                    w[q]
                );
                worst = worst.max(rel);
            }
        }
    }
    println!("cables: worst {worst:.2e} of the largest entry");
    // IEEE 13's published LineCode.mtx606 (ohm/mi, nF/mi, 6 figures), computed from the
    // same cable by the OpenDSS of 2016: 0.14.5 differs from it by up to 2.1e-5 ohm/mi
    // in R and 1e-5 in X (the figures below; a wrong strand count or radius moves them
    // by 1e-2). Bound 5e-5 ohm/mi.
    let l = lines["cn606"];
    let per_mi = 1.609344;
    let mut d = (0.0f64, 0.0f64);
    for (i, j, r, x) in [
        (0, 0, 0.791721, 0.438352),
        (1, 0, 0.318476, 0.0276838),
        (2, 0, 0.28345, -0.0184204),
        (1, 1, 0.781649, 0.396697),
    ] {
        let e = entry(l, i, j);
        d.0 = d.0.max((e[0] * per_mi - r).abs());
        d.1 = d.1.max((e[1] * per_mi - x).abs());
    }
    println!("mtx606: R within {:.1e}, X within {:.1e} ohm/mi", d.0, d.1);
    assert!(d.0 < 5e-5 && d.1 < 5e-5, "{d:?}");
    // C: 383.958 nF/mi now against 383.948 published (the insulation formula's log
    // over 6 figures of input); bound 0.02 nF/mi.
    assert!((entry(l, 0, 0)[2] * per_mi - 383.948).abs() < 0.02);
}

/// Bad cable data is an error naming the element, not a panic.
#[test]
fn bad_cable_data_is_an_error() {
    let text = "Clear\nNew Circuit.c basekv=12.47\n\
        New CNData.bad k=13 DiaStrand=0.064 Rstrand=2.8 InsLayer=0.22 DiaIns=1.06 DiaCable=0.01\n\
        ~ Rac=0.0767 GMRac=0.2 diam=0.573 Runits=kft Radunits=in GMRunits=in\n\
        New LineGeometry.g nconds=1 nphases=1 units=ft cond=1 cncable=bad x=0 h=-4\n\
        New Line.l bus1=sourcebus.1 bus2=b.1 geometry=g length=1\n";
    let e = plant::dss::read_str(text, Path::new("bad.dss"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("Line.l") && e.contains("DiaCable"), "{e}");
}
