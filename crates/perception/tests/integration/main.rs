//! perception's integration tests, in one binary so OpenCV and tract are linked once.

mod camera;
mod db_crash;
mod face_fixtures;
mod vision_actor;
