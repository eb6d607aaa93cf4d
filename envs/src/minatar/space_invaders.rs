//! Space Invaders: a cannon on the bottom row shoots upward at a block of aliens that sweeps sideways,
//! steps down at the walls, speeds up as it thins out and shoots back; +1 per alien, a faster block after
//! each cleared wave (with ramping), and the episode ends when an alien or an alien bullet reaches the
//! cannon. The game draws no random numbers.

use super::game::{Action, Game, Planes};
use super::rng::LegacyRandom;

const CANNON: usize = 0;
const ALIEN: usize = 1;
const ALIEN_LEFT: usize = 2;
const ALIEN_RIGHT: usize = 3;
const FRIENDLY_BULLET: usize = 4;
const ENEMY_BULLET: usize = 5;

const SHOT_COOL_DOWN: i32 = 5;
const ALIEN_MOVE_INTERVAL: i32 = 12;
/// With ramping, each new wave moves one frame faster, down to this interval.
const FASTEST_WAVE_INTERVAL: i32 = 6;
const ALIEN_SHOT_INTERVAL: i32 = 10;

/// Rows 0 to 3, columns 2 to 7 (bit x of a row is column x).
const WAVE: [u16; 10] = [0xFC, 0xFC, 0xFC, 0xFC, 0, 0, 0, 0, 0, 0];
const COLUMNS: u16 = 0x3FF;

pub(super) struct SpaceInvaders {
    ramping: bool,
    cannon: i32,
    /// Occupancy bitmaps, one `u16` per row.
    aliens: [u16; 10],
    friendly_bullets: [u16; 10],
    enemy_bullets: [u16; 10],
    /// -1 while the block sweeps left, +1 while it sweeps right.
    alien_dir: i32,
    /// Frames between block moves for this wave, before thinning shortens it.
    wave_interval: i32,
    move_timer: i32,
    alien_shot_timer: i32,
    shot_timer: i32,
}

fn count(map: &[u16; 10]) -> i32 {
    map.iter().map(|row| row.count_ones() as i32).sum()
}

fn any_in_column(map: &[u16; 10], x: i32) -> bool {
    map.iter().any(|row| row & (1 << x) != 0)
}

impl SpaceInvaders {
    fn cannon_hit(&self, map: &[u16; 10]) -> bool {
        map[9] & (1 << self.cannon) != 0
    }

    /// The shooter: in the column nearest the cannon that holds an alien (the left one on a tie), the
    /// lowest alien.
    fn shooter(&self) -> Option<(usize, i32)> {
        (0..10)
            .flat_map(|d| [self.cannon - d, self.cannon + d])
            .filter(|x| (0..=9).contains(x))
            .find_map(|x| {
                let lowest = self.aliens.iter().rposition(|row| row & (1 << x) != 0)?;
                Some((lowest, x))
            })
    }
}

impl Game for SpaceInvaders {
    const CHANNELS: usize = 6;

    fn new(ramping: bool) -> Self {
        SpaceInvaders {
            ramping,
            cannon: 5,
            aliens: WAVE,
            friendly_bullets: [0; 10],
            enemy_bullets: [0; 10],
            alien_dir: -1,
            wave_interval: ALIEN_MOVE_INTERVAL,
            move_timer: ALIEN_MOVE_INTERVAL,
            alien_shot_timer: ALIEN_SHOT_INTERVAL,
            shot_timer: 0,
        }
    }

    fn reset(&mut self, _rng: &mut LegacyRandom) {
        *self = SpaceInvaders::new(self.ramping);
    }

    fn act(&mut self, action: Action, _rng: &mut LegacyRandom) -> (i32, bool) {
        let mut terminal = false;
        match action {
            Action::Fire if self.shot_timer == 0 => {
                self.friendly_bullets[9] |= 1 << self.cannon;
                self.shot_timer = SHOT_COOL_DOWN;
            }
            Action::Left => self.cannon = (self.cannon - 1).max(0),
            Action::Right => self.cannon = (self.cannon + 1).min(9),
            _ => {}
        }

        // Bullets advance one row; a bullet leaving the board is gone.
        self.friendly_bullets.rotate_left(1);
        self.friendly_bullets[9] = 0;
        self.enemy_bullets.rotate_right(1);
        self.enemy_bullets[0] = 0;
        terminal |= self.cannon_hit(&self.enemy_bullets);

        terminal |= self.cannon_hit(&self.aliens);
        if self.move_timer == 0 {
            self.move_timer = count(&self.aliens).min(self.wave_interval);
            let at_wall = (self.alien_dir < 0 && any_in_column(&self.aliens, 0))
                || (self.alien_dir > 0 && any_in_column(&self.aliens, 9));
            if at_wall {
                self.alien_dir = -self.alien_dir;
                terminal |= self.aliens[9] != 0;
                // The block steps down; the reference rolls the map, so a bottom row wraps to the top.
                self.aliens.rotate_right(1);
            } else {
                for row in &mut self.aliens {
                    *row = if self.alien_dir > 0 {
                        ((*row << 1) | (*row >> 9)) & COLUMNS
                    } else {
                        (*row >> 1) | ((*row & 1) << 9)
                    };
                }
            }
            terminal |= self.cannon_hit(&self.aliens);
        }
        if self.alien_shot_timer == 0 {
            self.alien_shot_timer = ALIEN_SHOT_INTERVAL;
            if let Some((y, x)) = self.shooter() {
                self.enemy_bullets[y] |= 1 << x;
            }
        }

        let mut reward = 0;
        for (aliens, bullets) in self.aliens.iter_mut().zip(&mut self.friendly_bullets) {
            let hits = *aliens & *bullets;
            reward += hits.count_ones() as i32;
            *aliens &= !hits;
            *bullets &= !hits;
        }

        self.shot_timer -= i32::from(self.shot_timer > 0);
        self.move_timer -= 1;
        self.alien_shot_timer -= 1;
        if count(&self.aliens) == 0 {
            if self.ramping && self.wave_interval > FASTEST_WAVE_INTERVAL {
                self.wave_interval -= 1;
            }
            self.aliens = WAVE;
        }
        (reward, terminal)
    }

    fn render(&self, planes: &mut Planes<'_>) {
        planes.set(9, self.cannon, CANNON);
        planes.set_bits(&self.aliens, ALIEN);
        planes.set_bits(
            &self.aliens,
            if self.alien_dir < 0 {
                ALIEN_LEFT
            } else {
                ALIEN_RIGHT
            },
        );
        planes.set_bits(&self.friendly_bullets, FRIENDLY_BULLET);
        planes.set_bits(&self.enemy_bullets, ENEMY_BULLET);
    }
}
