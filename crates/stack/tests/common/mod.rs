//! What the supervisor tests share: a log sink they can read back and the
//! run options around it.

use sepf_stack::Options;
use std::io::Write;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// The supervisor's log, kept in memory for the assertions.
#[derive(Clone, Default)]
pub struct Sink(Arc<Mutex<Vec<u8>>>);

impl Write for Sink {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Sink {
    /// Everything logged so far.
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.0.lock().unwrap()).into_owned()
    }
}

/// Options that stop the run after `duration_ms` and log into `sink`.
pub fn opts(sink: &Sink, duration_ms: u64) -> Options {
    Options {
        duration: Some(Duration::from_millis(duration_ms)),
        log: Arc::new(Mutex::new(sink.clone())),
        ..Options::default()
    }
}
