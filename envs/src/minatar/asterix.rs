//! Asterix: the player moves freely over rows 1 to 8 while enemies and gold enter from the sides, one per
//! row at most; +1 per gold picked up, and the episode ends on touching an enemy. With ramping, entities
//! spawn more often and move faster as time passes.

use super::game::{Action, Game, Planes};
use super::rng::LegacyRandom;

const PLAYER: usize = 0;
const ENEMY: usize = 1;
const TRAIL: usize = 2;
const GOLD: usize = 3;

const RAMP_INTERVAL: i32 = 100;
const INITIAL_SPAWN_INTERVAL: i32 = 10;
const INITIAL_MOVE_INTERVAL: i32 = 5;

#[derive(Clone, Copy)]
struct Entity {
    x: i32,
    moving_right: bool,
    gold: bool,
}

pub(super) struct Asterix {
    ramping: bool,
    player_x: i32,
    player_y: i32,
    /// Slot `i` holds the entity of row `i + 1`.
    slots: [Option<Entity>; 8],
    spawn_interval: i32,
    spawn_timer: i32,
    move_interval: i32,
    move_timer: i32,
    ramp_timer: i32,
    ramps: i32,
}

impl Asterix {
    /// Draws a side and a kind, then (only if a row is free) which free row, counted from the top.
    fn spawn(&mut self, rng: &mut LegacyRandom) {
        let moving_right = rng.rand() < 0.5;
        let gold = rng.rand() < 1.0 / 3.0;
        let free = self.slots.iter().filter(|s| s.is_none()).count() as i32;
        if free == 0 {
            return;
        }
        let k = rng.randint(0, free) as usize;
        if let Some(slot) = self.slots.iter_mut().filter(|s| s.is_none()).nth(k) {
            *slot = Some(Entity {
                x: if moving_right { 0 } else { 9 },
                moving_right,
                gold,
            });
        }
    }

    /// Resolves the player meeting the entity in `slot`: gold is collected, an enemy ends the episode.
    fn meet(&mut self, slot: usize, reward: &mut i32, terminal: &mut bool) {
        if let Some(entity) = self.slots[slot] {
            if entity.x == self.player_x && slot as i32 + 1 == self.player_y {
                if entity.gold {
                    self.slots[slot] = None;
                    *reward += 1;
                } else {
                    *terminal = true;
                }
            }
        }
    }
}

impl Game for Asterix {
    const CHANNELS: usize = 4;

    fn new(ramping: bool) -> Self {
        Asterix {
            ramping,
            player_x: 5,
            player_y: 5,
            slots: [None; 8],
            spawn_interval: INITIAL_SPAWN_INTERVAL,
            spawn_timer: INITIAL_SPAWN_INTERVAL,
            move_interval: INITIAL_MOVE_INTERVAL,
            move_timer: INITIAL_MOVE_INTERVAL,
            ramp_timer: RAMP_INTERVAL,
            ramps: 0,
        }
    }

    fn reset(&mut self, _rng: &mut LegacyRandom) {
        *self = Asterix::new(self.ramping);
    }

    fn act(&mut self, action: Action, rng: &mut LegacyRandom) -> (i32, bool) {
        let mut reward = 0;
        let mut terminal = false;
        if self.spawn_timer == 0 {
            self.spawn(rng);
            self.spawn_timer = self.spawn_interval;
        }
        match action {
            Action::Left => self.player_x = (self.player_x - 1).max(0),
            Action::Right => self.player_x = (self.player_x + 1).min(9),
            Action::Up => self.player_y = (self.player_y - 1).max(1),
            Action::Down => self.player_y = (self.player_y + 1).min(8),
            _ => {}
        }

        for slot in 0..self.slots.len() {
            self.meet(slot, &mut reward, &mut terminal);
        }
        if self.move_timer == 0 {
            self.move_timer = self.move_interval;
            for slot in 0..self.slots.len() {
                if let Some(entity) = &mut self.slots[slot] {
                    entity.x += if entity.moving_right { 1 } else { -1 };
                    if !(0..=9).contains(&entity.x) {
                        self.slots[slot] = None;
                    } else {
                        self.meet(slot, &mut reward, &mut terminal);
                    }
                }
            }
        }
        self.spawn_timer -= 1;
        self.move_timer -= 1;

        if self.ramping && (self.spawn_interval > 1 || self.move_interval > 1) {
            if self.ramp_timer >= 0 {
                self.ramp_timer -= 1;
            } else {
                // Movement speeds up on every other ramp, spawning on every ramp.
                if self.move_interval > 1 && self.ramps % 2 == 1 {
                    self.move_interval -= 1;
                }
                if self.spawn_interval > 1 {
                    self.spawn_interval -= 1;
                }
                self.ramps += 1;
                self.ramp_timer = RAMP_INTERVAL;
            }
        }
        (reward, terminal)
    }

    fn render(&self, planes: &mut Planes<'_>) {
        planes.set(self.player_y, self.player_x, PLAYER);
        for (slot, entity) in self.slots.iter().enumerate() {
            if let Some(e) = entity {
                let y = slot as i32 + 1;
                planes.set(y, e.x, if e.gold { GOLD } else { ENEMY });
                let back_x = if e.moving_right { e.x - 1 } else { e.x + 1 };
                if (0..=9).contains(&back_x) {
                    planes.set(y, back_x, TRAIL);
                }
            }
        }
    }
}
