//! The `deft.v1.Planner` handlers, one file per RPC (`plan.rs`, `validate.rs`, `plan_sequence.rs`,
//! `get_model_info.rs`, `put_scene.rs`, `get_scene.rs`, `list_scenes.rs`, `delete_scene.rs`), each run
//! in the one frame of `call.rs` over the shared [`State`](state::State) of `state.rs`.

pub mod call;
mod delete_scene;
mod get_model_info;
mod get_scene;
mod list_scenes;
mod plan;
mod plan_sequence;
mod put_scene;
mod scene_store;
pub(crate) mod state;
mod validate;

use self::call::call;
use self::state::State;
use crate::pb;
use std::sync::Arc;
use tonic::{Request, Response, Status};

/// The `deft.v1.Planner` implementation.
pub(crate) struct PlannerService {
    pub(crate) state: Arc<State>,
}

#[tonic::async_trait]
impl pb::planner_server::Planner for PlannerService {
    async fn plan(
        &self,
        request: Request<pb::PlanRequest>,
    ) -> Result<Response<pb::PlanResponse>, Status> {
        let (metadata, ext, msg) = request.into_parts();
        let body = move |s, c| plan::plan(s, c, msg);
        call(&self.state, "Plan", &metadata, &ext, body).await
    }

    async fn validate(
        &self,
        request: Request<pb::ValidateRequest>,
    ) -> Result<Response<pb::ValidateResponse>, Status> {
        let (metadata, ext, msg) = request.into_parts();
        let body = move |s, c| validate::validate(s, c, msg);
        call(&self.state, "Validate", &metadata, &ext, body).await
    }

    async fn plan_sequence(
        &self,
        request: Request<pb::PlanSequenceRequest>,
    ) -> Result<Response<pb::PlanSequenceResponse>, Status> {
        let (metadata, ext, msg) = request.into_parts();
        let body = move |s, c| plan_sequence::plan_sequence(s, c, msg);
        call(&self.state, "PlanSequence", &metadata, &ext, body).await
    }

    async fn get_model_info(
        &self,
        request: Request<pb::GetModelInfoRequest>,
    ) -> Result<Response<pb::GetModelInfoResponse>, Status> {
        let (metadata, ext, msg) = request.into_parts();
        let body = move |s, c| get_model_info::get_model_info(s, c, msg);
        call(&self.state, "GetModelInfo", &metadata, &ext, body).await
    }

    async fn put_scene(
        &self,
        request: Request<pb::PutSceneRequest>,
    ) -> Result<Response<pb::PutSceneResponse>, Status> {
        let (metadata, ext, msg) = request.into_parts();
        let body = move |s, c| put_scene::put_scene(s, c, msg);
        call(&self.state, "PutScene", &metadata, &ext, body).await
    }

    async fn get_scene(
        &self,
        request: Request<pb::GetSceneRequest>,
    ) -> Result<Response<pb::GetSceneResponse>, Status> {
        let (metadata, ext, msg) = request.into_parts();
        let body = move |s, c| get_scene::get_scene(s, c, msg);
        call(&self.state, "GetScene", &metadata, &ext, body).await
    }

    async fn list_scenes(
        &self,
        request: Request<pb::ListScenesRequest>,
    ) -> Result<Response<pb::ListScenesResponse>, Status> {
        let (metadata, ext, msg) = request.into_parts();
        let body = move |s, c| list_scenes::list_scenes(s, c, msg);
        call(&self.state, "ListScenes", &metadata, &ext, body).await
    }

    async fn delete_scene(
        &self,
        request: Request<pb::DeleteSceneRequest>,
    ) -> Result<Response<pb::DeleteSceneResponse>, Status> {
        let (metadata, ext, msg) = request.into_parts();
        let body = move |s, c| delete_scene::delete_scene(s, c, msg);
        call(&self.state, "DeleteScene", &metadata, &ext, body).await
    }
}
