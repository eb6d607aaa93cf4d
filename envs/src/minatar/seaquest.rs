//! Seaquest: a two-cell submarine shoots enemy fish and enemy submarines (+1 each; enemy subs shoot back),
//! picks up divers (six at most) and must surface for oxygen, which needs a diver on board. Surfacing
//! costs one diver, or with six on board returns all of them for a bonus of one point per tenth of oxygen
//! left; every surfacing ramps difficulty. The episode ends on contact with an enemy or its bullet, when
//! oxygen runs out, or on surfacing with no diver.
//!
//! The reference keeps entities in Python lists that it mutates while iterating over them in reverse,
//! removing elements by value; the loops below follow those semantics ([`Reversed`], [`remove_visited`])
//! rather than rely on entities never being equal. Two quirks of the reference show in observations and
//! are kept: an enemy sub removed during its update still runs its shot clock and may fire that frame,
//! and the diver count goes below zero after a six-diver surfacing ([`Seaquest::surface`]).

use super::game::{Action, Game, Planes};
use super::rng::LegacyRandom;

const SUB_FRONT: usize = 0;
const SUB_BACK: usize = 1;
const FRIENDLY_BULLET: usize = 2;
const TRAIL: usize = 3;
const ENEMY_BULLET: usize = 4;
const ENEMY_FISH: usize = 5;
const ENEMY_SUB: usize = 6;
const OXYGEN_GAUGE: usize = 7;
const DIVER_GAUGE: usize = 8;
const DIVER: usize = 9;

const MAX_OXYGEN: i32 = 200;
const MAX_DIVERS: i32 = 6;
const INITIAL_SPAWN_INTERVAL: i32 = 20;
const DIVER_SPAWN_INTERVAL: i32 = 30;
const INITIAL_MOVE_INTERVAL: i32 = 5;
const DIVER_MOVE_INTERVAL: i32 = 5;
const SHOT_COOL_DOWN: i32 = 5;
const ENEMY_SHOT_INTERVAL: i32 = 10;
/// Lists start with room for more entities than play produces, so stepping does not allocate (a list
/// that outgrew it would keep its larger buffer).
const LIST_CAPACITY: usize = 32;

#[derive(Clone, Copy, PartialEq)]
struct Bullet {
    x: i32,
    y: i32,
    moving_right: bool,
}

/// An enemy fish or a diver.
#[derive(Clone, Copy, PartialEq)]
struct Swimmer {
    x: i32,
    y: i32,
    moving_right: bool,
    move_timer: i32,
}

#[derive(Clone, Copy, PartialEq)]
struct EnemySub {
    x: i32,
    y: i32,
    moving_right: bool,
    move_timer: i32,
    shot_timer: i32,
}

fn step_x(moving_right: bool) -> i32 {
    if moving_right {
        1
    } else {
        -1
    }
}

fn on_board(x: i32) -> bool {
    (0..=9).contains(&x)
}

/// The indices that Python's `reversed(list)` yields while the loop body changes the list: counting down
/// from the end, and stopping as soon as the next index is outside the list as it is now.
struct Reversed(isize);

impl Reversed {
    fn new(len: usize) -> Self {
        Reversed(len as isize - 1)
    }

    fn next(&mut self, len: usize) -> Option<usize> {
        let i = usize::try_from(self.0).ok().filter(|&i| i < len)?;
        self.0 -= 1;
        Some(i)
    }
}

/// Removes, as Python's `list.remove(element)` does (the first element equal to it), the element that a
/// loop visits at index `at`, and says where that element is afterwards: nowhere if it was the one
/// removed, one place earlier if an equal element before it went instead.
fn remove_visited<T: Copy + PartialEq>(list: &mut Vec<T>, at: usize) -> Option<usize> {
    let value = list[at];
    let first = list.iter().position(|e| *e == value)?;
    list.remove(first);
    (first < at).then(|| at - 1)
}

#[derive(Default)]
pub(super) struct Seaquest {
    ramping: bool,
    oxygen: i32,
    /// Divers on board; the reference lets it fall below zero (see [`Seaquest::surface`]).
    divers_held: i32,
    sub_x: i32,
    sub_y: i32,
    facing_right: bool,
    /// The sub is at the surface and has already been resupplied there.
    surfaced: bool,
    friendly_bullets: Vec<Bullet>,
    enemy_bullets: Vec<Bullet>,
    fish: Vec<Swimmer>,
    subs: Vec<EnemySub>,
    divers: Vec<Swimmer>,
    enemy_spawn_interval: i32,
    enemy_spawn_timer: i32,
    diver_spawn_timer: i32,
    enemy_move_interval: i32,
    ramps: i32,
    shot_timer: i32,
}

impl Seaquest {
    fn at_sub(&self, x: i32, y: i32) -> bool {
        x == self.sub_x && y == self.sub_y
    }

    /// Draws a side, a kind and a row (all three even when the spawn is then cancelled); an enemy is not
    /// placed in a row where another one travels the other way.
    fn spawn_enemy(&mut self, rng: &mut LegacyRandom) {
        let moving_right = rng.rand() < 0.5;
        let is_sub = rng.rand() < 1.0 / 3.0;
        let y = rng.randint(1, 9);
        let x = if moving_right { 0 } else { 9 };
        let opposed = |other_y: i32, other_right: bool| other_y == y && other_right != moving_right;
        if self.subs.iter().any(|s| opposed(s.y, s.moving_right))
            || self.fish.iter().any(|f| opposed(f.y, f.moving_right))
        {
            return;
        }
        let move_timer = self.enemy_move_interval;
        if is_sub {
            self.subs.push(EnemySub {
                x,
                y,
                moving_right,
                move_timer,
                shot_timer: ENEMY_SHOT_INTERVAL,
            });
        } else {
            self.fish.push(Swimmer {
                x,
                y,
                moving_right,
                move_timer,
            });
        }
    }

    fn spawn_diver(&mut self, rng: &mut LegacyRandom) {
        let moving_right = rng.rand() < 0.5;
        let y = rng.randint(1, 9);
        let x = if moving_right { 0 } else { 9 };
        self.divers.push(Swimmer {
            x,
            y,
            moving_right,
            move_timer: DIVER_MOVE_INTERVAL,
        });
    }

    /// Bullets fly one cell; one that meets a fish (looked for first) or an enemy sub removes it.
    fn move_friendly_bullets(&mut self) -> i32 {
        let mut reward = 0;
        let mut visit = Reversed::new(self.friendly_bullets.len());
        while let Some(i) = visit.next(self.friendly_bullets.len()) {
            let b = &mut self.friendly_bullets[i];
            b.x += step_x(b.moving_right);
            let b = *b;
            if !on_board(b.x) {
                remove_visited(&mut self.friendly_bullets, i);
            } else if let Some(k) = self.fish.iter().position(|f| (f.x, f.y) == (b.x, b.y)) {
                self.fish.remove(k);
                remove_visited(&mut self.friendly_bullets, i);
                reward += 1;
            } else if let Some(k) = self.subs.iter().position(|s| (s.x, s.y) == (b.x, b.y)) {
                self.subs.remove(k);
                remove_visited(&mut self.friendly_bullets, i);
                reward += 1;
            }
        }
        reward
    }

    /// A diver the sub touches, before or after the diver's move, climbs aboard while there is room.
    fn move_divers(&mut self) {
        let mut visit = Reversed::new(self.divers.len());
        while let Some(i) = visit.next(self.divers.len()) {
            let d = self.divers[i];
            if self.at_sub(d.x, d.y) && self.divers_held < MAX_DIVERS {
                remove_visited(&mut self.divers, i);
                self.divers_held += 1;
            } else if d.move_timer == 0 {
                let d = &mut self.divers[i];
                d.move_timer = DIVER_MOVE_INTERVAL;
                d.x += step_x(d.moving_right);
                let d = *d;
                if !on_board(d.x) {
                    remove_visited(&mut self.divers, i);
                } else if self.at_sub(d.x, d.y) && self.divers_held < MAX_DIVERS {
                    remove_visited(&mut self.divers, i);
                    self.divers_held += 1;
                }
            } else {
                self.divers[i].move_timer -= 1;
            }
        }
    }

    /// The first friendly bullet on (x, y), if any, is used up; returns whether there was one.
    fn take_bullet_at(&mut self, x: i32, y: i32) -> bool {
        match self
            .friendly_bullets
            .iter()
            .position(|b| (b.x, b.y) == (x, y))
        {
            Some(k) => {
                self.friendly_bullets.remove(k);
                true
            }
            None => false,
        }
    }

    /// Enemy subs move and shoot. Returns the reward for subs that ran into bullets, and sets `terminal`
    /// when one meets the player's sub.
    fn move_enemy_subs(&mut self, terminal: &mut bool) -> i32 {
        let mut reward = 0;
        let mut visit = Reversed::new(self.subs.len());
        while let Some(i) = visit.next(self.subs.len()) {
            let mut s = self.subs[i];
            let mut home = Some(i);
            if self.at_sub(s.x, s.y) {
                *terminal = true;
            }
            if s.move_timer == 0 {
                s.move_timer = self.enemy_move_interval;
                s.x += step_x(s.moving_right);
                self.subs[i] = s;
                if !on_board(s.x) {
                    home = remove_visited(&mut self.subs, i);
                } else if self.at_sub(s.x, s.y) {
                    *terminal = true;
                } else if self.take_bullet_at(s.x, s.y) {
                    home = remove_visited(&mut self.subs, i);
                    reward += 1;
                }
            } else {
                s.move_timer -= 1;
            }
            // The shot clock runs even for a sub just removed, which may fire from off the board.
            if s.shot_timer == 0 {
                s.shot_timer = ENEMY_SHOT_INTERVAL;
                self.enemy_bullets.push(Bullet {
                    x: s.x,
                    y: s.y,
                    moving_right: s.moving_right,
                });
            } else {
                s.shot_timer -= 1;
            }
            if let Some(k) = home {
                self.subs[k] = s;
            }
        }
        reward
    }

    fn move_enemy_bullets(&mut self, terminal: &mut bool) {
        let mut visit = Reversed::new(self.enemy_bullets.len());
        while let Some(i) = visit.next(self.enemy_bullets.len()) {
            let b = self.enemy_bullets[i];
            if self.at_sub(b.x, b.y) {
                *terminal = true;
            }
            let b = &mut self.enemy_bullets[i];
            b.x += step_x(b.moving_right);
            let b = *b;
            if !on_board(b.x) {
                remove_visited(&mut self.enemy_bullets, i);
            } else if self.at_sub(b.x, b.y) {
                *terminal = true;
            }
        }
    }

    /// Fish move; returns the reward for fish that ran into bullets, and sets `terminal` when one meets
    /// the player's sub.
    fn move_fish(&mut self, terminal: &mut bool) -> i32 {
        let mut reward = 0;
        let mut visit = Reversed::new(self.fish.len());
        while let Some(i) = visit.next(self.fish.len()) {
            let f = self.fish[i];
            if self.at_sub(f.x, f.y) {
                *terminal = true;
            }
            if f.move_timer == 0 {
                let f = &mut self.fish[i];
                f.move_timer = self.enemy_move_interval;
                f.x += step_x(f.moving_right);
                let f = *f;
                if !on_board(f.x) {
                    remove_visited(&mut self.fish, i);
                } else if self.at_sub(f.x, f.y) {
                    *terminal = true;
                } else if self.take_bullet_at(f.x, f.y) {
                    remove_visited(&mut self.fish, i);
                    reward += 1;
                }
            } else {
                self.fish[i].move_timer -= 1;
            }
        }
        reward
    }

    /// Resupplies at the surface and returns the bonus. With six divers aboard all of them are returned
    /// (the count is zeroed) before the one diver every surfacing costs is taken, so the count goes to -1;
    /// the reference keeps that, and a negative count neither ends the episode on surfacing nor stops
    /// pickups.
    fn surface(&mut self) -> i32 {
        self.surfaced = true;
        let mut bonus = 0;
        if self.divers_held == MAX_DIVERS {
            self.divers_held = 0;
            bonus = (self.oxygen * 10).div_euclid(MAX_OXYGEN);
        }
        self.oxygen = MAX_OXYGEN;
        self.divers_held -= 1;
        if self.ramping && (self.enemy_spawn_interval > 1 || self.enemy_move_interval > 2) {
            // Enemies speed up on every other ramp (down to an interval of 2) and spawn more often on every one.
            if self.enemy_move_interval > 2 && self.ramps % 2 == 1 {
                self.enemy_move_interval -= 1;
            }
            if self.enemy_spawn_interval > 1 {
                self.enemy_spawn_interval -= 1;
            }
            self.ramps += 1;
        }
        bonus
    }
}

impl Game for Seaquest {
    const CHANNELS: usize = 10;

    fn new(ramping: bool) -> Self {
        Seaquest {
            ramping,
            friendly_bullets: Vec::with_capacity(LIST_CAPACITY),
            enemy_bullets: Vec::with_capacity(LIST_CAPACITY),
            fish: Vec::with_capacity(LIST_CAPACITY),
            subs: Vec::with_capacity(LIST_CAPACITY),
            divers: Vec::with_capacity(LIST_CAPACITY),
            ..Seaquest::default()
        }
    }

    fn reset(&mut self, _rng: &mut LegacyRandom) {
        // Clearing keeps the lists' capacity.
        self.friendly_bullets.clear();
        self.enemy_bullets.clear();
        self.fish.clear();
        self.subs.clear();
        self.divers.clear();
        self.oxygen = MAX_OXYGEN;
        self.divers_held = 0;
        self.sub_x = 5;
        self.sub_y = 0;
        self.facing_right = false;
        self.surfaced = true;
        self.enemy_spawn_interval = INITIAL_SPAWN_INTERVAL;
        self.enemy_spawn_timer = INITIAL_SPAWN_INTERVAL;
        self.diver_spawn_timer = DIVER_SPAWN_INTERVAL;
        self.enemy_move_interval = INITIAL_MOVE_INTERVAL;
        self.ramps = 0;
        self.shot_timer = 0;
    }

    fn act(&mut self, action: Action, rng: &mut LegacyRandom) -> (i32, bool) {
        let mut terminal = false;
        if self.enemy_spawn_timer == 0 {
            self.spawn_enemy(rng);
            self.enemy_spawn_timer = self.enemy_spawn_interval;
        }
        if self.diver_spawn_timer == 0 {
            self.spawn_diver(rng);
            self.diver_spawn_timer = DIVER_SPAWN_INTERVAL;
        }

        match action {
            Action::Fire if self.shot_timer == 0 => {
                self.friendly_bullets.push(Bullet {
                    x: self.sub_x,
                    y: self.sub_y,
                    moving_right: self.facing_right,
                });
                self.shot_timer = SHOT_COOL_DOWN;
            }
            Action::Left => {
                self.sub_x = (self.sub_x - 1).max(0);
                self.facing_right = false;
            }
            Action::Right => {
                self.sub_x = (self.sub_x + 1).min(9);
                self.facing_right = true;
            }
            Action::Up => self.sub_y = (self.sub_y - 1).max(0),
            Action::Down => self.sub_y = (self.sub_y + 1).min(8),
            _ => {}
        }

        let mut reward = self.move_friendly_bullets();
        self.move_divers();
        reward += self.move_enemy_subs(&mut terminal);
        self.move_enemy_bullets(&mut terminal);
        reward += self.move_fish(&mut terminal);

        self.enemy_spawn_timer -= i32::from(self.enemy_spawn_timer > 0);
        self.diver_spawn_timer -= i32::from(self.diver_spawn_timer > 0);
        self.shot_timer -= i32::from(self.shot_timer > 0);
        if self.oxygen <= 0 {
            terminal = true;
        }
        if self.sub_y > 0 {
            self.oxygen -= 1;
            self.surfaced = false;
        } else if !self.surfaced {
            if self.divers_held == 0 {
                terminal = true;
            } else {
                reward += self.surface();
            }
        }
        (reward, terminal)
    }

    fn render(&self, planes: &mut Planes<'_>) {
        planes.set(self.sub_y, self.sub_x, SUB_FRONT);
        let back_x = if self.facing_right {
            self.sub_x - 1
        } else {
            self.sub_x + 1
        };
        planes.set(self.sub_y, back_x, SUB_BACK);
        for x in 0..self.oxygen.max(0) * 10 / MAX_OXYGEN {
            planes.set(9, x, OXYGEN_GAUGE);
        }
        // A count of zero or below shows an empty gauge.
        for x in 9 - self.divers_held.max(0)..9 {
            planes.set(9, x, DIVER_GAUGE);
        }
        for b in &self.friendly_bullets {
            planes.set(b.y, b.x, FRIENDLY_BULLET);
        }
        for b in &self.enemy_bullets {
            planes.set(b.y, b.x, ENEMY_BULLET);
        }
        let mut draw_with_trail = |x: i32, y: i32, moving_right: bool, channel: usize| {
            planes.set(y, x, channel);
            let back_x = x - step_x(moving_right);
            if on_board(back_x) {
                planes.set(y, back_x, TRAIL);
            }
        };
        for f in &self.fish {
            draw_with_trail(f.x, f.y, f.moving_right, ENEMY_FISH);
        }
        for s in &self.subs {
            draw_with_trail(s.x, s.y, s.moving_right, ENEMY_SUB);
        }
        for d in &self.divers {
            draw_with_trail(d.x, d.y, d.moving_right, DIVER);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An enemy sub that moves onto a bullet is removed, yet still fires that frame. Random play almost
    /// never reaches this, so the expected values come from the Python package on a set-up state:
    /// `env = Environment('seaquest', sticky_action_prob=0.0); env.seed(0); env.reset(); g = env.env;
    /// g.sub_x, g.sub_y, g.sub_or = 1, 3, True; g.f_bullets = [[3, 3, True]];
    /// g.e_subs = [[5, 3, False, 0, 0]]; g.surface = False`, then `env.act(0)` gives `(1, False)`,
    /// `g.e_bullets == [[3, 3, False]]`, and `np.argwhere(env.state())` the cells below.
    #[test]
    fn a_sub_removed_by_a_bullet_still_fires() {
        let mut rng = LegacyRandom::new(0);
        let mut game = Seaquest::new(true);
        game.reset(&mut rng);
        (game.sub_x, game.sub_y, game.facing_right, game.surfaced) = (1, 3, true, false);
        game.friendly_bullets.push(Bullet {
            x: 3,
            y: 3,
            moving_right: true,
        });
        game.subs.push(EnemySub {
            x: 5,
            y: 3,
            moving_right: false,
            move_timer: 0,
            shot_timer: 0,
        });

        assert_eq!(game.act(Action::Noop, &mut rng), (1, false));
        assert!(game.subs.is_empty() && game.friendly_bullets.is_empty());
        assert!(
            game.enemy_bullets
                == [Bullet {
                    x: 3,
                    y: 3,
                    moving_right: false
                }]
        );

        let mut obs = [0; 1000];
        game.render(&mut Planes {
            buf: &mut obs,
            channels: Seaquest::CHANNELS,
        });
        let set: Vec<[usize; 3]> = (0..1000)
            .filter(|&i| obs[i] == 1)
            .map(|i| [i / 100, i / 10 % 10, i % 10])
            .collect();
        let mut expected = vec![[3, 0, 1], [3, 1, 0], [3, 3, 4]];
        expected.extend((0..9).map(|x| [9, x, 7]));
        assert_eq!(set, expected);
    }
}
