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
