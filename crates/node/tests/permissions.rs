//! Every file a domain has in `/dev/shm` is owner-only, including the
//! per-domain node counter iceoryx2 creates world-writable (0666).

use std::os::unix::fs::PermissionsExt;

use sepf_msgs::{OperatorCommand, VehicleState};
use sepf_node::testing::TestDomain;
use sepf_node::{is_global_mgmt_segment, NodeContext, SHM_DIR};

fn shm_files(domain: &str) -> Vec<(std::path::PathBuf, u32)> {
    let prefix = sepf_msgs::iceoryx2_prefix(domain).unwrap();
    std::fs::read_dir(SHM_DIR)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .map(|e| {
            let mode = e.metadata().unwrap().permissions().mode() & 0o777;
            (e.path(), mode)
        })
        .collect()
}

#[test]
fn shared_memory_of_a_domain_is_owner_only() {
    let domain = TestDomain::new("perm");
    {
        let a = NodeContext::new(&domain.name, "a").unwrap();
        let _p = a.publisher::<VehicleState>().unwrap();
        let _c = a.cloud_publisher(64).unwrap();
        let b = NodeContext::new(&domain.name, "b").unwrap();
        let _s = b.subscriber::<VehicleState>().unwrap();
        let _cs = b.cloud_subscriber().unwrap();
        let _q = b.publisher::<OperatorCommand>().unwrap();
        let files = shm_files(&domain.name);
        assert!(
            files.iter().any(|(p, _)| is_global_mgmt_segment(p)),
            "{files:?}"
        );
        assert!(files.len() > 5, "{files:?}");
        let open: Vec<_> = files.iter().filter(|(_, m)| m & 0o077 != 0).collect();
        assert!(open.is_empty(), "group/other access: {open:?}");
    }
    domain.assert_clean_then_sweep();
}

/// A node under `domain` must be refused because of `path`, and say so.
fn assert_refused(domain: &str, path: &std::path::Path, why: &str) {
    match NodeContext::new(domain, "victim") {
        Err(e @ sepf_node::NodeContextError::ForeignFile { .. }) => {
            let text = e.to_string();
            assert!(text.contains(&path.display().to_string()), "{text}");
            assert!(text.contains(why), "{text}");
        }
        Err(e) => panic!("refused for another reason: {e}"),
        Ok(_) => panic!("a node was made over {}", path.display()),
    }
}

#[test]
fn a_symbolic_link_planted_in_the_domain_is_refused() {
    // Another user cannot be simulated without privileges, but a link is
    // refused whoever made it: iceoryx2 would follow it.
    let domain = TestDomain::new("plant");
    let prefix = sepf_msgs::iceoryx2_prefix(&domain.name).unwrap();
    let link =
        std::path::Path::new(SHM_DIR).join(format!("{prefix}planted_node.0_10_0.global_mgmt"));
    std::os::unix::fs::symlink("/nonexistent/sepf-target", &link).unwrap();
    assert_refused(&domain.name, &link, "is a symbolic link");
    std::fs::remove_file(&link).unwrap();
    // With the link gone the domain works.
    drop(NodeContext::new(&domain.name, "after").unwrap());
    domain.assert_clean_then_sweep();
}

#[test]
fn a_file_another_user_made_in_the_domain_is_refused() {
    // Making a file owned by someone else needs root (chown); CI runs as
    // root. Without it the test cannot check what it is for: it fails and
    // says so (like tests/security.rs), never passes having checked nothing.
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    assert_eq!(
        me, 0,
        "TEST CANNOT RUN: it needs root to chown a file to another uid"
    );
    let domain = TestDomain::new("foreign");
    let prefix = sepf_msgs::iceoryx2_prefix(&domain.name).unwrap();
    // What an attacker would make: the domain's node counter, world-writable,
    // before the stack starts (iceoryx2 opens an existing one).
    let file = std::path::Path::new(SHM_DIR).join(format!("{prefix}early_node.0_10_0.global_mgmt"));
    std::fs::write(&file, [0u8; 64]).unwrap();
    std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o666)).unwrap();
    std::os::unix::fs::chown(&file, Some(65534), Some(65534)).unwrap();
    assert_refused(&domain.name, &file, "is owned by uid 65534");
    std::fs::remove_file(&file).unwrap();
    drop(NodeContext::new(&domain.name, "after").unwrap());
    domain.assert_clean_then_sweep();
}
