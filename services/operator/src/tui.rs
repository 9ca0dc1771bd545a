//! The terminal for the keyboard teleop: checked, put in raw mode on the
//! alternate screen, and restored on every way out (drop of the guard on a
//! normal return, a SIGINT/SIGTERM that ended the WaitSet loop, Esc/Ctrl-C,
//! an error; a panic through the panic hook).

use std::io::{IsTerminal, Stdout};
use std::sync::atomic::{AtomicBool, Ordering};

use ratatui::backend::CrosstermBackend;
use ratatui::crossterm::event::{KeyboardEnhancementFlags, PushKeyboardEnhancementFlags};
use ratatui::crossterm::{cursor, event, execute, terminal};
use ratatui::Terminal;

/// Why `--source keyboard` cannot run here, if it cannot.
pub fn check_terminal() -> Result<(), String> {
    let hint = "the keyboard source reads keys in raw mode and draws a live view: run it in a \
                terminal (over SSH: `ssh -t`), or in a stack file with `tty = true` on this \
                process";
    if !std::io::stdout().is_terminal() {
        return Err(format!("stdout is not a terminal; {hint}"));
    }
    if !std::io::stdin().is_terminal() {
        return Err(format!("stdin is not a terminal; {hint}"));
    }
    Ok(())
}

/// Whether the terminal is ours right now (raw mode, alternate screen).
static ACTIVE: AtomicBool = AtomicBool::new(false);
/// Whether we pushed kitty keyboard flags (to pop them again).
static PUSHED_FLAGS: AtomicBool = AtomicBool::new(false);
static HOOK: std::sync::Once = std::sync::Once::new();

/// Puts the terminal back as it was; idempotent, safe from the panic hook.
pub fn restore() {
    if !ACTIVE.swap(false, Ordering::SeqCst) {
        return;
    }
    let mut out = std::io::stdout();
    if PUSHED_FLAGS.swap(false, Ordering::SeqCst) {
        let _ = execute!(out, event::PopKeyboardEnhancementFlags);
    }
    let _ = execute!(out, terminal::LeaveAlternateScreen, cursor::Show);
    let _ = terminal::disable_raw_mode();
}

/// How keys are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum KeyProtocol {
    /// Ask the terminal for real key releases (kitty keyboard protocol);
    /// fall back to key repeats when it does not answer that it can.
    Auto,
    /// Key repeats only (never query the terminal).
    Legacy,
}

/// The terminal while the teleop runs; restores it when dropped.
pub struct TerminalGuard {
    /// The ratatui terminal on stdout.
    pub terminal: Terminal<CrosstermBackend<Stdout>>,
    releases: bool,
}

impl TerminalGuard {
    /// Raw mode, alternate screen, hidden cursor; with `Auto`, the kitty
    /// keyboard protocol when the terminal supports it. Installs the panic
    /// hook that restores the terminal before the panic message prints.
    pub fn enter(protocol: KeyProtocol) -> std::io::Result<Self> {
        HOOK.call_once(|| {
            let previous = std::panic::take_hook();
            std::panic::set_hook(Box::new(move |info| {
                restore();
                previous(info);
            }));
        });
        terminal::enable_raw_mode()?;
        ACTIVE.store(true, Ordering::SeqCst);
        let setup = (|| {
            let mut out = std::io::stdout();
            // Cleared here, not with `Terminal::clear` (that queries the
            // cursor position, a round trip to the terminal).
            execute!(
                out,
                terminal::EnterAlternateScreen,
                cursor::Hide,
                terminal::Clear(terminal::ClearType::All)
            )?;
            let releases = protocol == KeyProtocol::Auto
                && terminal::supports_keyboard_enhancement().unwrap_or(false);
            if releases {
                execute!(
                    out,
                    PushKeyboardEnhancementFlags(
                        KeyboardEnhancementFlags::DISAMBIGUATE_ESCAPE_CODES
                            | KeyboardEnhancementFlags::REPORT_EVENT_TYPES
                    )
                )?;
                PUSHED_FLAGS.store(true, Ordering::SeqCst);
            }
            let terminal = Terminal::new(CrosstermBackend::new(out))?;
            Ok(Self { terminal, releases })
        })();
        if setup.is_err() {
            restore();
        }
        setup
    }

    /// The terminal reports key releases (kitty protocol on).
    pub fn reports_releases(&self) -> bool {
        self.releases
    }
}

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        restore();
    }
}
