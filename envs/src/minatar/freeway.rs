//! Freeway: a chicken in column 4 crosses eight lanes of wrapping traffic, moving at most every third
//! frame; +1 per crossing, after which it starts again at the bottom and every car gets a new speed; a car
//! sends it back to the bottom. The episode ends after 2500 frames (terminal on the 2501st step).

use super::game::{Action, Game, Planes};
use super::rng::LegacyRandom;

const CHICKEN: usize = 0;
const CAR: usize = 1;
/// Trail channels: car speed 1 (moves every frame) to 5 (every fifth frame) are channels 2 to 6.
const FIRST_TRAIL: usize = 2;

const CHICKEN_X: i32 = 4;
const MOVE_COOL_DOWN: i32 = 3;
const TIME_LIMIT: i32 = 2500;

#[derive(Clone, Copy)]
struct Car {
    x: i32,
    timer: i32,
    /// Frames per move (1 to 5) times the direction (+1 right, -1 left).
    velocity: i32,
}

pub(super) struct Freeway {
    /// Car `i` drives in row `i + 1`.
    cars: [Car; 8],
    chicken_y: i32,
    move_timer: i32,
    time_left: i32,
}

impl Freeway {
    /// New speeds and directions for every car, keeping positions unless `restart` puts them in column 0.
    fn randomize_cars(&mut self, rng: &mut LegacyRandom, restart: bool) {
        let mut speeds = [0; 8];
        for speed in &mut speeds {
            *speed = rng.randint(1, 6);
        }
        for (car, speed) in self.cars.iter_mut().zip(speeds) {
            // The reference takes the sign of rand() - 0.5; a draw of exactly 0.5 (probability 2^-53)
            // would give a car of speed 0 that its own rendering cannot draw, so it counts as right.
            let velocity = if rng.rand() < 0.5 { -speed } else { speed };
            car.velocity = velocity;
            car.timer = speed;
            if restart {
                car.x = 0;
            }
        }
    }

    fn hits_chicken(&self, car: &Car, row: i32) -> bool {
        car.x == CHICKEN_X && row == self.chicken_y
    }
}

impl Game for Freeway {
    const CHANNELS: usize = 7;

    fn new(_ramping: bool) -> Self {
        Freeway {
            cars: [Car {
                x: 0,
                timer: 1,
                velocity: 1,
            }; 8],
            chicken_y: 9,
            move_timer: MOVE_COOL_DOWN,
            time_left: TIME_LIMIT,
        }
    }

    fn reset(&mut self, rng: &mut LegacyRandom) {
        self.randomize_cars(rng, true);
        self.chicken_y = 9;
        self.move_timer = MOVE_COOL_DOWN;
        self.time_left = TIME_LIMIT;
    }

    fn act(&mut self, action: Action, rng: &mut LegacyRandom) -> (i32, bool) {
        let mut reward = 0;
        match action {
            Action::Up if self.move_timer == 0 => {
                self.move_timer = MOVE_COOL_DOWN;
                self.chicken_y = (self.chicken_y - 1).max(0);
            }
            Action::Down if self.move_timer == 0 => {
                self.move_timer = MOVE_COOL_DOWN;
                self.chicken_y = (self.chicken_y + 1).min(9);
            }
            _ => {}
        }
        if self.chicken_y == 0 {
            reward += 1;
            self.randomize_cars(rng, false);
            self.chicken_y = 9;
        }

        for i in 0..self.cars.len() {
            let row = i as i32 + 1;
            let mut car = self.cars[i];
            // A car hits the chicken where it stands and again where it moves to.
            if self.hits_chicken(&car, row) {
                self.chicken_y = 9;
            }
            if car.timer == 0 {
                car.timer = car.velocity.abs();
                car.x = (car.x + car.velocity.signum()).rem_euclid(10);
                if self.hits_chicken(&car, row) {
                    self.chicken_y = 9;
                }
            } else {
                car.timer -= 1;
            }
            self.cars[i] = car;
        }

        self.move_timer -= i32::from(self.move_timer > 0);
        self.time_left -= 1;
        (reward, self.time_left < 0)
    }

    fn render(&self, planes: &mut Planes<'_>) {
        planes.set(self.chicken_y, CHICKEN_X, CHICKEN);
        for (i, car) in self.cars.iter().enumerate() {
            let row = i as i32 + 1;
            planes.set(row, car.x, CAR);
            let back_x = (car.x - car.velocity.signum()).rem_euclid(10);
            planes.set(
                row,
                back_x,
                FIRST_TRAIL + car.velocity.unsigned_abs() as usize - 1,
            );
        }
    }
}
