//! Shared by the integration tests: a fresh random domain per test that is
//! swept on drop, so a failing test does not leave files for the next run.

#![allow(dead_code)]

use sepf_node::{domain_leftovers, remove_domain_leftovers};

pub struct TestDomain {
    pub name: String,
}

impl TestDomain {
    pub fn new(tag: &str) -> Self {
        Self {
            name: format!("sepft_{tag}_{:012x}", rand::random::<u64>() >> 16),
        }
    }

    pub fn leftovers(&self) -> Vec<std::path::PathBuf> {
        domain_leftovers(&self.name).expect("listing leftovers")
    }
}

impl Drop for TestDomain {
    fn drop(&mut self) {
        let _ = remove_domain_leftovers(&self.name);
    }
}
