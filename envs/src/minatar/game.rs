//! What every native MinAtar game is written against: the six actions, the rules of a game ([`Game`],
//! sticky actions apart) and the zeroed observation planes it draws into.

use super::rng::LegacyRandom;

/// The six MinAtar actions, in the order of their indices.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Action {
    Noop,
    Left,
    Up,
    Right,
    Down,
    Fire,
}

impl Action {
    pub(super) fn from_index(i: u8) -> Action {
        [
            Action::Noop,
            Action::Left,
            Action::Up,
            Action::Right,
            Action::Down,
            Action::Fire,
        ][usize::from(i)]
    }
}

/// The rules of one game, apart from sticky actions, which are common to all.
pub(super) trait Game: Send + 'static {
    const CHANNELS: usize;
    /// A placeholder state; the first `reset` gives the real one.
    fn new(ramping: bool) -> Self;
    fn reset(&mut self, rng: &mut LegacyRandom);
    /// Advances one frame of a running episode; returns the reward and whether the episode ended.
    fn act(&mut self, action: Action, rng: &mut LegacyRandom) -> (i32, bool);
    fn render(&self, planes: &mut Planes<'_>);
}

/// A zeroed observation buffer that a game draws into.
pub(super) struct Planes<'a> {
    pub(super) buf: &'a mut [u8],
    pub(super) channels: usize,
}

impl Planes<'_> {
    /// Sets cell (row `y`, column `x`) of `channel`; the games only draw inside the 10x10 board.
    pub(super) fn set(&mut self, y: i32, x: i32, channel: usize) {
        self.buf[(y as usize * 10 + x as usize) * self.channels + channel] = 1;
    }

    /// Sets the cells of `channel` whose bits are set in `rows` (bit x of `rows[y]` is column x).
    pub(super) fn set_bits(&mut self, rows: &[u16; 10], channel: usize) {
        for (y, &row) in rows.iter().enumerate() {
            let mut bits = row;
            while bits != 0 {
                let x = bits.trailing_zeros();
                self.set(y as i32, x as i32, channel);
                bits &= bits - 1;
            }
        }
    }
}
