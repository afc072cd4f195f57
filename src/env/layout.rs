//! The JSON layout format: an explicit world, optionally with an OpenDoors task order.

use super::grid::{Cell, Color, DoorState, World};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Layout {
    /// Side of the square grid, outer walls included.
    pub size: usize,
    /// MiniGrid's `see_through_walls`; when false, walls and closed doors occlude the view.
    #[serde(default)]
    pub see_through_walls: bool,
    pub agent: AgentSpec,
    /// Interior wall cells.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub walls: Vec<[usize; 2]>,
    #[serde(default)]
    pub doors: Vec<DoorSpec>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub objects: Vec<ObjectSpec>,
    /// An object the agent holds at the start.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub carrying: Option<CarriedSpec>,
    /// Door colours to open, in order. Without it the world has MiniGrid dynamics only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task: Option<Vec<Color>>,
    /// Step limit of the task; defaults to `(N+1)·(size−2)` for N task doors.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_steps: Option<usize>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentSpec {
    pub pos: [usize; 2],
    /// 0 east, 1 south, 2 west, 3 north.
    pub dir: u8,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DoorSpec {
    pub pos: [usize; 2],
    pub color: Color,
    pub state: DoorState,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PickableKind {
    Key,
    Ball,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    #[serde(rename = "type")]
    pub kind: PickableKind,
    pub color: Color,
    pub pos: [usize; 2],
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CarriedSpec {
    #[serde(rename = "type")]
    pub kind: PickableKind,
    pub color: Color,
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum LayoutError {
    #[error("size must be between 3 and 64, got {0}")]
    Size(usize),
    #[error("{field} at [{x}, {y}] is not an interior cell of a {size}x{size} grid")]
    OutOfBounds {
        field: String,
        x: usize,
        y: usize,
        size: usize,
    },
    #[error("{field} at [{x}, {y}] overlaps another item")]
    Overlap { field: String, x: usize, y: usize },
    #[error("agent.dir must be 0..=3, got {0}")]
    Direction(u8),
    #[error("task colour {0} has no door in the layout")]
    MissingTaskDoor(Color),
    #[error("task colour {0} has more than one door; the target would be ambiguous")]
    AmbiguousTaskDoor(Color),
    #[error("task lists colour {0} twice")]
    RepeatedTaskColor(Color),
    #[error("task must list at least one colour")]
    EmptyTask,
    #[error("max_steps must be at least 1 and needs a task")]
    MaxSteps,
}

fn pickable(kind: PickableKind, color: Color) -> Cell {
    match kind {
        PickableKind::Key => Cell::Key(color),
        PickableKind::Ball => Cell::Ball(color),
    }
}

impl Layout {
    pub fn from_json(text: &str) -> anyhow::Result<Layout> {
        let layout: Layout = serde_json::from_str(text)?;
        layout.validate()?;
        Ok(layout)
    }

    pub fn validate(&self) -> Result<(), LayoutError> {
        self.build_world().map(|_| ())?;
        if self.max_steps == Some(0) || (self.max_steps.is_some() && self.task.is_none()) {
            return Err(LayoutError::MaxSteps);
        }
        if let Some(task) = &self.task {
            if task.is_empty() {
                return Err(LayoutError::EmptyTask);
            }
            for (k, color) in task.iter().enumerate() {
                if task[..k].contains(color) {
                    return Err(LayoutError::RepeatedTaskColor(*color));
                }
                match self.doors.iter().filter(|d| d.color == *color).count() {
                    0 => return Err(LayoutError::MissingTaskDoor(*color)),
                    1 => {}
                    _ => return Err(LayoutError::AmbiguousTaskDoor(*color)),
                }
            }
        }
        Ok(())
    }

    /// Builds the world, checking bounds and overlaps.
    pub fn build_world(&self) -> Result<World, LayoutError> {
        let n = self.size;
        if !(3..=64).contains(&n) {
            return Err(LayoutError::Size(n));
        }
        if self.agent.dir > 3 {
            return Err(LayoutError::Direction(self.agent.dir));
        }
        let mut world = World::new(n, self.see_through_walls);
        let mut taken = vec![false; n * n];
        let mut place = |field: String, [x, y]: [usize; 2]| -> Result<(), LayoutError> {
            if x == 0 || y == 0 || x >= n - 1 || y >= n - 1 {
                return Err(LayoutError::OutOfBounds {
                    field,
                    x,
                    y,
                    size: n,
                });
            }
            if std::mem::replace(&mut taken[y * n + x], true) {
                return Err(LayoutError::Overlap { field, x, y });
            }
            Ok(())
        };
        for (k, pos) in self.walls.iter().enumerate() {
            place(format!("walls[{k}]"), *pos)?;
            world.set(pos[0], pos[1], Cell::Wall);
        }
        for (k, door) in self.doors.iter().enumerate() {
            place(format!("doors[{k}].pos"), door.pos)?;
            world.set(
                door.pos[0],
                door.pos[1],
                Cell::Door {
                    color: door.color,
                    state: door.state,
                },
            );
        }
        for (k, obj) in self.objects.iter().enumerate() {
            place(format!("objects[{k}].pos"), obj.pos)?;
            world.set(obj.pos[0], obj.pos[1], pickable(obj.kind, obj.color));
        }
        // The agent may stand in an open door (MiniGrid lets it walk through), nowhere else taken.
        let [ax, ay] = self.agent.pos;
        let in_open_door = ax < n
            && ay < n
            && matches!(
                world.get(ax, ay),
                Cell::Door {
                    state: DoorState::Open,
                    ..
                }
            );
        if !in_open_door {
            place("agent.pos".into(), self.agent.pos)?;
        }
        world.agent_pos = (ax, ay);
        world.agent_dir = self.agent.dir;
        world.carrying = self.carrying.map(|c| pickable(c.kind, c.color));
        Ok(world)
    }

    /// Describes a world (and task order) as a layout; the inverse of [`Layout::build_world`].
    pub fn from_world(world: &World, task: Option<Vec<Color>>) -> Layout {
        let n = world.size();
        let (mut walls, mut doors, mut objects) = (Vec::new(), Vec::new(), Vec::new());
        for y in 1..n - 1 {
            for x in 1..n - 1 {
                match world.get(x, y) {
                    Cell::Empty => {}
                    Cell::Wall => walls.push([x, y]),
                    Cell::Door { color, state } => doors.push(DoorSpec {
                        pos: [x, y],
                        color,
                        state,
                    }),
                    Cell::Key(color) => objects.push(ObjectSpec {
                        kind: PickableKind::Key,
                        color,
                        pos: [x, y],
                    }),
                    Cell::Ball(color) => objects.push(ObjectSpec {
                        kind: PickableKind::Ball,
                        color,
                        pos: [x, y],
                    }),
                }
            }
        }
        let carrying = world.carrying.and_then(|c| match c {
            Cell::Key(color) => Some(CarriedSpec {
                kind: PickableKind::Key,
                color,
            }),
            Cell::Ball(color) => Some(CarriedSpec {
                kind: PickableKind::Ball,
                color,
            }),
            _ => None,
        });
        Layout {
            size: n,
            see_through_walls: world.see_through_walls,
            agent: AgentSpec {
                pos: [world.agent_pos.0, world.agent_pos.1],
                dir: world.agent_dir,
            },
            walls,
            doors,
            objects,
            carrying,
            task,
            max_steps: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_documented_example_and_round_trips() {
        let text = r#"{"size": 9, "see_through_walls": true, "agent": {"pos": [1, 1], "dir": 0},
            "doors": [{"pos": [5, 2], "color": "blue", "state": "locked"},
                      {"pos": [3, 3], "color": "red", "state": "closed"},
                      {"pos": [6, 6], "color": "yellow", "state": "open"}],
            "objects": [{"type": "key", "color": "blue", "pos": [2, 5]}],
            "task": ["red", "blue", "yellow"]}"#;
        let layout = Layout::from_json(text).unwrap();
        let world = layout.build_world().unwrap();
        assert_eq!(
            world.get(5, 2),
            Cell::Door {
                color: Color::Blue,
                state: DoorState::Locked
            }
        );
        assert_eq!(Layout::from_world(&world, layout.task.clone()), layout);
    }

    #[test]
    fn an_agent_in_an_open_door_round_trips() {
        // Walking through an open door is a reachable state, so its layout must load again.
        let text = r#"{"size": 6, "agent": {"pos": [2, 1], "dir": 0}, "doors": [{"pos": [2, 1], "color": "red", "state": "open"}]}"#;
        let layout = Layout::from_json(text).unwrap();
        let world = layout.build_world().unwrap();
        assert_eq!(world.agent_pos, (2, 1));
        assert_eq!(Layout::from_world(&world, None), layout);
    }

    #[test]
    fn rejects_bad_layouts_naming_the_field() {
        let closed = r#"{"size": 6, "agent": {"pos": [1, 1], "dir": 0}, "doors": [{"pos": [1, 1], "color": "red", "state": "closed"}]}"#;
        let err = Layout::from_json(closed).unwrap_err().to_string();
        assert!(err.contains("agent.pos"), "{err}");
        let two_doors = r#"{"size": 6, "agent": {"pos": [1, 1], "dir": 0}, "doors": [{"pos": [2, 1], "color": "red", "state": "open"}, {"pos": [2, 1], "color": "blue", "state": "open"}]}"#;
        let err = Layout::from_json(two_doors).unwrap_err().to_string();
        assert!(err.contains("doors[1].pos"), "{err}");
        let edge = r#"{"size": 6, "agent": {"pos": [5, 1], "dir": 0}}"#;
        assert!(
            Layout::from_json(edge)
                .unwrap_err()
                .to_string()
                .contains("agent.pos")
        );
        let task = r#"{"size": 6, "agent": {"pos": [1, 1], "dir": 0}, "task": ["red"]}"#;
        assert!(
            Layout::from_json(task)
                .unwrap_err()
                .to_string()
                .contains("red")
        );
    }
}
