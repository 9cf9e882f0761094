//! `app/careful.xml`, the yarpmanager application: it must start `careful serve` with options the
//! command accepts and connect the streams the experiment publishes to the ports the service
//! opens (the names come from the library, so a renamed port breaks this test, not a lab's set-up).

use careful::experiment::ports::{self, ServicePort, DEFAULT_PREFIX};
use std::process::Command;

fn app() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/app/careful.xml"))
        .expect("app/careful.xml")
}

#[test]
fn the_application_connects_every_source_to_its_service_port() {
    let text = app();
    let doc = roxmltree::Document::parse(&text).expect("app/careful.xml is XML");
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "application");
    let child = |n: roxmltree::Node, tag: &str| {
        n.children()
            .find(|c| c.has_tag_name(tag))
            .and_then(|c| c.text())
            .map(str::trim)
            .unwrap_or_default()
            .to_string()
    };
    let connections: Vec<(String, String)> = root
        .children()
        .filter(|c| c.has_tag_name("connection"))
        .map(|c| (child(c, "from"), child(c, "to")))
        .collect();
    let want = [
        (ports::MOCAP_PORT, ServicePort::Mocap),
        (ports::CAMERA_PORT, ServicePort::Camera),
        (ports::KEYS_PORT, ServicePort::Keys),
    ];
    for (from, to) in want {
        let to = to.name(DEFAULT_PREFIX);
        assert!(
            connections.iter().any(|(f, t)| f == from && *t == to),
            "no connection {from} -> {to} in {connections:?}"
        );
    }
    // yarpview shows the service's debug image, not the raw camera.
    let debug = ServicePort::DebugImage.name(DEFAULT_PREFIX);
    assert!(
        connections
            .iter()
            .any(|(f, t)| *f == debug && t == "/yarpview/careful/img:i"),
        "yarpview does not read {debug}: {connections:?}"
    );
    assert!(
        !connections
            .iter()
            .any(|(f, t)| f == ports::CAMERA_PORT && t.starts_with("/yarpview")),
        "yarpview still reads the camera: {connections:?}"
    );
    let module = root
        .children()
        .find(|c| c.has_tag_name("module"))
        .expect("a <module>");
    assert_eq!(child(module, "name"), "careful");
    let params = child(module, "parameters");
    assert!(params.starts_with("serve "), "{params}");
    // The parameters parse as `careful serve` options (--help stops before anything starts).
    let out = Command::new(env!("CARGO_BIN_EXE_careful"))
        .args(params.split_whitespace())
        .arg("--help")
        .output()
        .expect("run careful");
    assert!(
        out.status.success(),
        "careful {params} --help: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The help lists the scope port's fields, by index, in the row's order, and names the
    // debug image's port.
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(help.contains("NAME/debug/image:o"), "{help}");
    for (i, (name, _)) in careful::service::scope::FIELDS.iter().enumerate() {
        assert!(
            help.contains(&format!("{i:>2} {name}: ")),
            "{name} not in --help: {help}"
        );
    }
    let bad = Command::new(env!("CARGO_BIN_EXE_careful"))
        .args(["serve", "--no-such-option", "--help"])
        .output()
        .expect("run careful");
    assert!(!bad.status.success(), "an unknown option must be refused");
}

/// `app/careful-scope.xml`, the yarpscope layout: every graph reads `/careful/scope:o` at an
/// index the row has, titled with that field's name (the names come from the library).
#[test]
fn the_scope_layout_plots_fields_of_the_scope_port_by_their_names() {
    use careful::service::scope::FIELDS;
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/app/careful-scope.xml"
    ))
    .expect("app/careful-scope.xml");
    let doc = roxmltree::Document::parse(&text).expect("app/careful-scope.xml is XML");
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "portscope");
    let graphs: Vec<roxmltree::Node> = root
        .descendants()
        .filter(|n| n.has_tag_name("graph"))
        .collect();
    assert!(graphs.len() >= 8, "{} graphs", graphs.len());
    let mut plotted = Vec::new();
    for g in graphs {
        assert!(g.parent().is_some_and(|p| p.has_tag_name("plot")));
        assert_eq!(
            g.attribute("remote"),
            Some(ServicePort::Scope.name(DEFAULT_PREFIX).as_str())
        );
        let index: usize = g
            .attribute("index")
            .and_then(|i| i.parse().ok())
            .expect("an index");
        assert!(index < FIELDS.len(), "index {index}");
        assert_eq!(g.attribute("title"), Some(FIELDS[index].0), "index {index}");
        plotted.push(FIELDS[index].0);
    }
    for want in [
        "hand_speed",
        "flow_speed",
        "phase",
        "mocap_p_careful",
        "fused_p_careful",
    ] {
        assert!(plotted.contains(&want), "{want} not plotted: {plotted:?}");
    }
}

/// The application as yarpmanager loads it (real `yarpmanager-console` from
/// `CAREFUL_YARP_BIN`, when set): the service, yarpview and yarpscope, and the connections.
#[test]
fn yarpmanager_loads_the_application_with_its_viewers() {
    let Some(bin) = std::env::var_os("CAREFUL_YARP_BIN") else {
        eprintln!("CAREFUL_YARP_BIN not set: yarpmanager-console not run");
        return;
    };
    let tool = std::path::Path::new(&bin).join("yarpmanager-console");
    let home = tempfile::tempdir().unwrap();
    let mut child = Command::new(tool)
        .arg("--application")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/app/careful.xml"))
        .env("HOME", home.path())
        .env("YARP_COLORED_OUTPUT", "0")
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run yarpmanager-console");
    {
        use std::io::Write;
        let mut stdin = child.stdin.take().unwrap();
        stdin.write_all(b"exit\n").unwrap();
    }
    let out = child.wait_with_output().unwrap();
    // Its listing is coloured whatever the terminal: strip the escapes.
    let raw = String::from_utf8_lossy(&out.stdout);
    let mut text = String::new();
    let mut esc = false;
    for c in raw.chars() {
        match (esc, c) {
            (false, '\u{1b}') => esc = true,
            (true, 'm') => esc = false,
            (true, _) => {}
            (false, c) => text.push(c),
        }
    }
    let modules = text
        .split("Modules:")
        .nth(1)
        .and_then(|t| t.split("Connections:").next())
        .unwrap_or_else(|| panic!("no module list in {text}"));
    for m in [
        "(0) careful [",
        "yarpview [",
        "yarpscope [",
        "[--xml app/careful-scope.xml]",
    ] {
        assert!(modules.contains(m), "no {m} in {modules}");
    }
    let connections = text.split("Connections:").nth(1).unwrap();
    let want = [
        format!(
            "{} - {}",
            ports::MOCAP_PORT,
            ServicePort::Mocap.name(DEFAULT_PREFIX)
        ),
        format!(
            "{} - {}",
            ports::CAMERA_PORT,
            ServicePort::Camera.name(DEFAULT_PREFIX)
        ),
        format!(
            "{} - {}",
            ports::KEYS_PORT,
            ServicePort::Keys.name(DEFAULT_PREFIX)
        ),
        format!(
            "{} - /yarpview/careful/img:i",
            ServicePort::DebugImage.name(DEFAULT_PREFIX)
        ),
    ];
    for c in want {
        assert!(connections.contains(&c), "no {c} in {connections}");
    }
    // yarpscope waits for the port it plots (a resource in the listing).
    assert!(connections.contains(&ServicePort::Scope.name(DEFAULT_PREFIX)));
}
