//! Breakout: a paddle on the bottom row bounces a diagonally moving ball into three rows of bricks;
//! +1 per brick, a fresh wall once the last brick is gone, and the episode ends when the ball is missed.

use super::game::{Action, Game, Planes};
use super::rng::LegacyRandom;

const PADDLE: usize = 0;
const BALL: usize = 1;
const TRAIL: usize = 2;
const BRICK: usize = 3;

/// Rows 1 to 3 full of bricks (bit x of a row is column x).
const WALL: [u16; 10] = [0, 0x3FF, 0x3FF, 0x3FF, 0, 0, 0, 0, 0, 0];

pub(super) struct Breakout {
    paddle: i32,
    ball_x: i32,
    ball_y: i32,
    /// Ball velocity, each component -1 or +1.
    dx: i32,
    dy: i32,
    /// Where the ball was before the last frame, drawn as its trail.
    last_x: i32,
    last_y: i32,
    bricks: [u16; 10],
    /// The ball broke a brick last frame: while it stays inside bricks it breaks no more.
    striking: bool,
}

impl Breakout {
    fn brick_at(&self, y: i32, x: i32) -> bool {
        self.bricks[y as usize] & (1 << x) != 0
    }
}

impl Game for Breakout {
    const CHANNELS: usize = 4;

    fn new(_ramping: bool) -> Self {
        Breakout {
            paddle: 4,
            ball_x: 0,
            ball_y: 3,
            dx: 1,
            dy: 1,
            last_x: 0,
            last_y: 3,
            bricks: WALL,
            striking: false,
        }
    }

    fn reset(&mut self, rng: &mut LegacyRandom) {
        // The ball starts on row 3 at one side wall, heading down and away from it.
        let from_right = rng.randint(0, 2) == 1;
        (self.ball_x, self.dx) = if from_right { (9, -1) } else { (0, 1) };
        self.ball_y = 3;
        self.dy = 1;
        self.last_x = self.ball_x;
        self.last_y = self.ball_y;
        self.paddle = 4;
        self.bricks = WALL;
        self.striking = false;
    }

    fn act(&mut self, action: Action, _rng: &mut LegacyRandom) -> (i32, bool) {
        let mut reward = 0;
        let mut terminal = false;
        match action {
            Action::Left => self.paddle = (self.paddle - 1).max(0),
            Action::Right => self.paddle = (self.paddle + 1).min(9),
            _ => {}
        }

        self.last_x = self.ball_x;
        self.last_y = self.ball_y;
        let mut x = self.ball_x + self.dx;
        let mut y = self.ball_y + self.dy;
        let mut in_brick = false;
        if !(0..=9).contains(&x) {
            x = x.clamp(0, 9);
            self.dx = -self.dx;
        }
        if y < 0 {
            y = 0;
            self.dy = -self.dy;
        } else if self.brick_at(y, x) {
            in_brick = true;
            if !self.striking {
                reward += 1;
                self.striking = true;
                self.bricks[y as usize] &= !(1 << x);
                y = self.last_y;
                self.dy = -self.dy;
            }
        } else if y == 9 {
            if self.bricks.iter().all(|&row| row == 0) {
                self.bricks = WALL;
            }
            // The paddle is tested where the ball was, then where it is going.
            if self.last_x == self.paddle {
                self.dy = -self.dy;
                y = self.last_y;
            } else if x == self.paddle {
                self.dx = -self.dx;
                self.dy = -self.dy;
                y = self.last_y;
            } else {
                terminal = true;
            }
        }
        if !in_brick {
            self.striking = false;
        }
        self.ball_x = x;
        self.ball_y = y;
        (reward, terminal)
    }

    fn render(&self, planes: &mut Planes<'_>) {
        planes.set(self.ball_y, self.ball_x, BALL);
        planes.set(9, self.paddle, PADDLE);
        planes.set(self.last_y, self.last_x, TRAIL);
        planes.set_bits(&self.bricks, BRICK);
    }
}
