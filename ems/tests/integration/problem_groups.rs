//! Load groups: nominal per-phase loads from the IEEE 123 feeder, the default grouping
//! checked against the feeder's switch topology, and demand from profiles.

use ems::groups::{
    capacitor_kvar_per_phase, demand_from_profile, ieee123_default_groups, load_phase_shares,
    nominal_per_phase, sections_by_switch, GroupError, LoadGroup, Phase, ShedMode,
};
use ems::profile::{parse_profile, read_profile, ProfileKind};
use std::path::Path;

fn ieee123() -> plant::network::Network {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/ieee123/IEEE123Master.dss");
    plant::dss::read_file(&p).unwrap().network
}

fn group(name: &str, loads: &[&str]) -> LoadGroup {
    LoadGroup {
        name: name.into(),
        loads: loads.iter().map(|s| s.to_string()).collect(),
        phases: None,
        priority: 1.0,
        critical: false,
        shed: ShedMode::Continuous { max_fraction: 1.0 },
    }
}

#[test]
fn phase_split_rules() {
    let net = ieee123();
    let get = |n: &str| net.loads.iter().find(|l| l.name == n).unwrap();
    assert_eq!(load_phase_shares(get("s2b")).unwrap(), [0.0, 1.0, 0.0]);
    assert_eq!(load_phase_shares(get("s35a")).unwrap(), [0.5, 0.5, 0.0]); // delta 1-2
    assert_eq!(load_phase_shares(get("s65c")).unwrap(), [0.5, 0.0, 0.5]); // delta 3-1
    let s47 = load_phase_shares(get("s47")).unwrap();
    for v in s47 {
        assert!((v - 1.0 / 3.0).abs() < 1e-15);
    }
    // A 1-phase delta load given one node (IEEE 34's `Bus1=832.1 Phases=1 Conn=Delta`):
    // OpenDSS grounds the conductor not given, as the power flow does, so the load is all
    // on that phase; a branch given as node 2 to node 0 likewise.
    let mut one = get("s35a").clone();
    one.bus1.nodes = vec![1];
    assert_eq!(load_phase_shares(&one).unwrap(), [1.0, 0.0, 0.0]);
    one.bus1.nodes = vec![2, 0];
    assert_eq!(load_phase_shares(&one).unwrap(), [0.0, 1.0, 0.0]);
    one.bus1.nodes = vec![0, 0];
    assert!(load_phase_shares(&one).is_err());
    one.bus1.nodes = vec![];
    assert!(load_phase_shares(&one).is_err());
}

#[test]
fn default_groups_cover_ieee123_and_follow_its_switch_sections() {
    let net = ieee123();
    let groups = ieee123_default_groups();
    let nominal = nominal_per_phase(&net, &groups).unwrap();
    let p: f64 = nominal.iter().map(|g| g.p_kw.iter().sum::<f64>()).sum();
    let q: f64 = nominal.iter().map(|g| g.q_kvar.iter().sum::<f64>()).sum();
    assert!(
        (p - 3490.0).abs() < 1e-9 && (q - 1920.0).abs() < 1e-9,
        "{p} {q}"
    );
    let members: usize = groups.iter().map(|g| g.loads.len()).sum();
    assert_eq!(members, 91);
    // Sections from the topology: the group's prefix names its switch.
    let sections = sections_by_switch(&net, "149");
    for g in &groups {
        let want = g.name.split('_').next().unwrap();
        for l in &g.loads {
            assert_eq!(sections[l], want, "{l} of {}", g.name);
        }
    }
    // The table in the module doc: kW, kvar per group.
    let table = [
        ("head_a", 360.0, 180.0),
        ("head_b", 80.0, 40.0),
        ("head_c", 320.0, 160.0),
        ("sw3_abc", 355.0, 245.0),
        ("sw3_a", 155.0, 85.0),
        ("sw3_b", 150.0, 90.0),
        ("sw3_c", 95.0, 50.0),
        ("sw2_abc", 140.0, 100.0),
        ("sw2_a", 160.0, 80.0),
        ("sw2_b", 135.0, 65.0),
        ("sw2_c", 115.0, 55.0),
        ("sw4_abc", 245.0, 180.0),
        ("sw4_a", 320.0, 160.0),
        ("sw4_b", 260.0, 130.0),
        ("sw4_c", 280.0, 140.0),
        ("sw5_a", 140.0, 70.0),
        ("sw5_b", 80.0, 40.0),
        ("sw5_c", 100.0, 50.0),
    ];
    for (g, (name, kw, kvar)) in nominal.iter().zip(table) {
        assert_eq!(g.group.name, name);
        assert!((g.p_kw.iter().sum::<f64>() - kw).abs() < 1e-9, "{name}");
        assert!((g.q_kvar.iter().sum::<f64>() - kvar).abs() < 1e-9, "{name}");
        println!(
            "{name:8} p_kw {:?} q_kvar {:?} phases {:?}",
            g.p_kw, g.q_kvar, g.phases
        );
    }
    // Block groups: one block per member, sized by the member's kW.
    for g in nominal.iter().filter(|g| g.group.name.starts_with("sw5")) {
        let ShedMode::Blocks { sizes } = &g.group.shed else {
            panic!("{} should shed in blocks", g.group.name)
        };
        let total: f64 = g.p_kw.iter().sum();
        for (l, s) in g.group.loads.iter().zip(sizes) {
            let load = net.loads.iter().find(|x| &x.name == l).unwrap();
            assert!((load.p_w / 1000.0 / total - s).abs() < 1e-12);
        }
    }
    let per_phase: [f64; 3] = (0..3)
        .map(|k| nominal.iter().map(|g| g.p_kw[k]).sum())
        .collect::<Vec<f64>>()
        .try_into()
        .unwrap();
    println!(
        "nominal kW per phase {per_phase:?}; capacitors kvar per phase {:?}",
        capacitor_kvar_per_phase(&net)
    );
    assert_eq!(capacitor_kvar_per_phase(&net), [250.0, 250.0, 250.0]);
}

#[test]
fn group_errors() {
    let net = ieee123();
    let all = ieee123_default_groups();
    // Unknown load.
    let mut g = all.clone();
    g[0].loads.push("s999z".into());
    assert!(matches!(
        nominal_per_phase(&net, &g),
        Err(GroupError::UnknownLoad { load, .. }) if load == "s999z"
    ));
    // A load in two groups.
    let mut g = all.clone();
    g[1].loads.push("s1a".into());
    assert!(matches!(
        nominal_per_phase(&net, &g),
        Err(GroupError::LoadInTwoGroups { .. })
    ));
    // Ungrouped loads.
    let g = vec![group("only", &["s1a"])];
    match nominal_per_phase(&net, &g) {
        Err(GroupError::Ungrouped { loads }) => assert_eq!(loads.len(), 90),
        other => panic!("{other:?}"),
    }
    // A member on an undeclared phase.
    let mut g = all.clone();
    g[0].phases = Some(vec![Phase::B]);
    assert!(matches!(
        nominal_per_phase(&net, &g),
        Err(GroupError::PhaseMismatch { phase: 'a', .. })
    ));
    // Bad blocks and fractions, duplicate names.
    for shed in [
        ShedMode::Blocks {
            sizes: vec![0.7, 0.6],
        },
        ShedMode::Blocks { sizes: vec![] },
        ShedMode::Blocks { sizes: vec![-0.1] },
        ShedMode::Continuous { max_fraction: 1.5 },
    ] {
        let mut g = all.clone();
        g[3].shed = shed;
        assert!(matches!(
            nominal_per_phase(&net, &g),
            Err(GroupError::BadDefinition { .. })
        ));
    }
    let mut g = all.clone();
    g[4].name = g[3].name.clone();
    assert!(matches!(
        nominal_per_phase(&net, &g),
        Err(GroupError::DuplicateGroup { .. })
    ));
}

#[test]
fn levels_of_blocks() {
    let b = ShedMode::Blocks {
        sizes: vec![0.5, 0.25, 0.25],
    };
    assert_eq!(b.levels(), vec![0.0, 0.25, 0.5, 0.75, 1.0]);
    assert_eq!(b.max_fraction(), 1.0);
}

#[test]
fn demand_from_each_profile_kind() {
    let net = ieee123();
    let nominal = nominal_per_phase(&net, &ieee123_default_groups()).unwrap();
    // Per-unit multiplier: the real summer day.
    let load = read_profile(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/load_ckt24_summer_peak_day.csv"),
        ProfileKind::LoadPerUnit,
    )
    .unwrap();
    let r = load.resample(&load.default_window(), 300.0).unwrap();
    let d = demand_from_profile(&nominal, &r).unwrap();
    assert_eq!(d.len(), 18);
    assert_eq!(d[0].p_kw.len(), 144);
    let e_kwh: f64 = d
        .iter()
        .map(|g| g.p_kw.iter().map(|p| p.iter().sum::<f64>()).sum::<f64>() * 300.0 / 3600.0)
        .sum();
    let expect = 3490.0 * load.energy_h(0, &load.default_window()).unwrap();
    assert!((e_kwh - expect).abs() < 1e-6 * expect, "{e_kwh} {expect}");
    println!("summer day demand {e_kwh:.1} kWh over 07-19 h");

    // kW per phase, spread by the nominal shares; kvar at the nominal power factor.
    let text = "time,p_a_kw,p_b_kw,p_c_kw\n2019-01-01T07:00:00,1000,500,800\n2019-01-01T19:00:00,1000,500,800\n";
    let p = parse_profile(text, Path::new("phase.csv"), ProfileKind::PhaseKw).unwrap();
    let r = p.resample(&p.default_window(), 3600.0).unwrap();
    let d = demand_from_profile(&nominal, &r).unwrap();
    for (k, want) in [1000.0, 500.0, 800.0].into_iter().enumerate() {
        let got: f64 = d.iter().map(|g| g.p_kw[5][k]).sum();
        assert!((got - want).abs() < 1e-9);
    }
    let head_a = &d[0];
    assert!((head_a.q_kvar[0][0] / head_a.p_kw[0][0] - 0.5).abs() < 1e-12);

    // kW per group; a missing group column and an unknown one are errors.
    let names: Vec<String> = nominal
        .iter()
        .map(|g| format!("{}_kw", g.group.name))
        .collect();
    let mut text = format!("time,{}\n", names.join(","));
    for t in ["2019-01-01T07:00:00", "2019-01-01T19:00:00"] {
        text += &format!("{t},{}\n", vec!["10"; names.len()].join(","));
    }
    let p = parse_profile(&text, Path::new("groups.csv"), ProfileKind::GroupKw).unwrap();
    let r = p.resample(&p.default_window(), 3600.0).unwrap();
    let d = demand_from_profile(&nominal, &r).unwrap();
    let sw3 = d.iter().find(|g| g.group.name == "sw3_abc").unwrap();
    assert!((sw3.p_kw[0].iter().sum::<f64>() - 10.0).abs() < 1e-12);
    let short = "time,head_a_kw\n2019-01-01T07:00:00,1\n2019-01-01T19:00:00,1\n";
    let p = parse_profile(short, Path::new("short.csv"), ProfileKind::GroupKw).unwrap();
    let r = p.resample(&p.default_window(), 3600.0).unwrap();
    assert!(matches!(
        demand_from_profile(&nominal, &r),
        Err(GroupError::MissingGroupColumn { .. })
    ));
    let bad = text.replacen("head_a_kw", "nosuch_kw", 1);
    let p = parse_profile(&bad, Path::new("bad.csv"), ProfileKind::GroupKw).unwrap();
    let r = p.resample(&p.default_window(), 3600.0).unwrap();
    assert!(matches!(
        demand_from_profile(&nominal, &r),
        Err(GroupError::UnknownGroupColumn { .. })
    ));
    // A PV profile is not a load profile.
    let pv = "time,value\n2019-01-01T07:00:00,0\n2019-01-01T19:00:00,0\n";
    let p = parse_profile(pv, Path::new("pv.csv"), ProfileKind::PvPerUnit).unwrap();
    let r = p.resample(&p.default_window(), 3600.0).unwrap();
    assert!(matches!(
        demand_from_profile(&nominal, &r),
        Err(GroupError::WrongProfileKind { .. })
    ));
    assert_eq!(r.pv_available_kw(5000.0).unwrap().len(), 12);
}
